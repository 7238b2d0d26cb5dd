"""Genomes: 360 float64 values (docs/MODEL.md section 5) and their `.npz` files."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

N_IN, N_MID, N_OUT, N_SENS = 12, 12, 15, 9
# (name, shape) in genome order.
LAYOUT = (
    ("W1", (N_MID, N_IN)),
    ("b1", (N_MID,)),
    ("W2", (N_OUT, N_MID)),
    ("b2", (N_OUT,)),
    ("eta", (N_SENS,)),
)
GENOME_LEN = sum(int(np.prod(shape)) for _, shape in LAYOUT)  # 360
_ETA_START = GENOME_LEN - N_SENS


class GenomeError(ValueError):
    """A genome (array or file) that cannot be used, with the reason."""


def check_genomes(g, what: str = "genome") -> np.ndarray:
    """Return `g` as a C-contiguous float64 (N, 360) array, or raise GenomeError."""
    arr = np.asarray(g)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != GENOME_LEN:
        raise GenomeError(f"{what}: expected {GENOME_LEN} values per genome, got shape {np.shape(g)}")
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
        raise GenomeError(f"{what}: expected numbers, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        name, idx = gene_name(int(j))
        raise GenomeError(f"{what}: genome {i} has a non-finite value ({arr[i, j]}) in {name}{idx}")
    return arr


def gene_name(j: int) -> tuple[str, tuple]:
    """The array name and index of gene j, e.g. (\"W2\", (3, 4))."""
    start = 0
    for name, shape in LAYOUT:
        size = int(np.prod(shape))
        if j < start + size:
            return name, tuple(int(v) for v in np.unravel_index(j - start, shape))
        start += size
    raise IndexError(j)


def split(genome: np.ndarray) -> dict[str, np.ndarray]:
    """The five named arrays (views) of one genome."""
    out, start = {}, 0
    for name, shape in LAYOUT:
        size = int(np.prod(shape))
        out[name] = genome[start : start + size].reshape(shape)
        start += size
    return out


def join(arrays: dict) -> np.ndarray:
    """One genome from the five named arrays; wrong shapes or non-finite values are refused."""
    parts = []
    for name, shape in LAYOUT:
        if name not in arrays:
            raise GenomeError(f"genome array {name} is missing (need {', '.join(n for n, _ in LAYOUT)})")
        a = np.asarray(arrays[name])
        if a.shape != shape:
            raise GenomeError(f"genome array {name} has shape {a.shape}, expected {shape}")
        try:
            a = a.astype(np.float64)
        except (TypeError, ValueError):
            raise GenomeError(f"genome array {name} does not hold numbers (dtype {a.dtype})") from None
        if not np.isfinite(a).all():
            raise GenomeError(f"genome array {name} holds a NaN or an infinity")
        parts.append(a.ravel())
    return np.concatenate(parts)


def save_genome(path, genome: np.ndarray, **meta) -> None:
    """Write one genome as `.npz` with the five named arrays (plus scalar metadata)."""
    g = check_genomes(genome)[0]
    extra = {k: np.asarray(v) for k, v in meta.items()}
    if hasattr(path, "write"):
        np.savez(path, **split(g), **extra)
        return
    with open(path, "wb") as fh:
        np.savez(fh, **split(g), **extra)


def load_genome(path: str | Path) -> np.ndarray:
    """Read one genome from `.npz` (the five named arrays)."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {name: data[name] for name, _ in LAYOUT if name in data.files}
    except FileNotFoundError:
        raise GenomeError(f"genome file {p} does not exist") from None
    except Exception as exc:  # a torn, flipped or foreign file: zipfile, zlib, numpy and OS errors alike
        raise GenomeError(f"genome file {p} is not a readable .npz file ({type(exc).__name__}: {exc})") from None
    try:
        return join(arrays)
    except GenomeError as exc:
        raise GenomeError(f"{p}: {exc}") from None


def genome_key(genome: np.ndarray) -> int:
    """A stable 64-bit identity of a genome's exact values (seeds per-genome noise)."""
    g = np.ascontiguousarray(genome, dtype=np.float64)
    return int.from_bytes(hashlib.sha256(g.tobytes()).digest()[:8], "little")


def random_genomes(rng: np.random.Generator, n: int, w_range: float = 0.3, eta_range: float = 0.03) -> np.ndarray:
    """Initial genomes (docs/MODEL.md section 7): weights/biases U(-w, w), learning rates U(-eta, eta)."""
    g = rng.uniform(-w_range, w_range, size=(n, GENOME_LEN))
    g[:, _ETA_START:] = rng.uniform(-eta_range, eta_range, size=(n, N_SENS))
    return g
