"""numba's `njit`, with the vector width chosen from this machine before anything compiles.

LLVM prefers 256-bit vectors even where the CPU has AVX-512; the kernel's straight-line network
step runs about a quarter faster with 512-bit vectors.  So, where the host CPU has AVX-512F and
the user has not set NUMBA_CPU_FEATURES, the host's features plus "-prefer-256-bit" are given to
numba.  Each machine decides for itself (numba's cache is keyed by CPU and features), so a
worker on another CPU compiles for its own.  `simd_bits()` says which width was chosen.

numba's on-disk cache is keyed by the timestamp of the file that defines a function only, not
by the files it inlines: after an update that changed `_step.py` or `fastexp.py` alone, the
kernel would load stale machine code.  So the cache directory is named after a digest of this
package's sources (`NUMBA_CACHE_DIR`, under the user's own setting if there is one).
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_PREFER_512 = "-prefer-256-bit"


def _choose() -> None:
    if "NUMBA_CPU_FEATURES" in os.environ or "numba" in sys.modules:
        return  # the user's choice, or too late: numba has read its configuration
    import llvmlite.binding as ll

    features = ll.get_host_cpu_features()
    if features.get("avx512f"):
        os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + "," + _PREFER_512


def source_digest(folder: Path) -> str:
    """A digest of the .py files of `folder` (names and contents)."""
    h = hashlib.sha256()
    for f in sorted(folder.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _cache_dir() -> None:
    if "numba" in sys.modules:
        return
    here = Path(__file__).resolve().parent
    base = os.environ.get("NUMBA_CACHE_DIR") or str(here / "__pycache__")
    if os.path.basename(base).startswith("model-"):
        base = os.path.dirname(base)  # set by a parent process (a worker's children)
    if not os.access(base if os.path.isdir(base) else here, os.W_OK):
        base = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "tmaze-numba")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(base, "model-" + source_digest(here))


_choose()
_cache_dir()

from numba import njit  # noqa: E402  (after the choice above)


def simd_bits() -> int:
    """The vector width the kernel is compiled for: 512 or 256 (or less, on older CPUs)."""
    from numba.core import config

    feats = config.CPU_FEATURES or ""
    return 512 if "+avx512f" in feats and _PREFER_512 in feats else 256


VEC = max(1, simd_bits() // 64)  # float64 values per SIMD vector of the compiled code

__all__ = ["VEC", "njit", "simd_bits"]
