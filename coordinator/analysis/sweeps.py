"""The paper's analysis experiments (docs/MODEL.md section 8) as sweeps of episodes run by the pool.

A sweep is a list of *conditions* (genome, token L, token R, noise level, episodes); each
condition's initial inputs are drawn from (seed, genome, condition) alone, so a sweep's numbers
do not depend on which worker ran which episode.  Every episode runs in the maze and with the
model parameters of the spec the Sweeper is given (a run's own, for `analyze RUN_DIR`).  Results
are cached per condition under `<out>/.cache/`, keyed by seed, parameters and maze, so an
interrupted sweep started again computes only what is missing.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import uuid
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.model.constants import JUDGMENTS, X_INIT
from common.model.genome import N_IN, genome_key
from common.settings import to_mapping
from common.wire.tmaze import EpisodesPayload, EpisodeWork

from ..inprocess import pool_client
from ..spec import RunSpec

log = logging.getLogger("coordinator.analysis")

LEVELS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)  # noise levels [paper]


@dataclass(frozen=True)
class Condition:
    genome: int  # index into the sweep's genomes
    left: int  # Position of token L (0: absent)
    right: int
    level: float  # noise: initial inputs 0.5 + U(-level, level)
    episodes: int
    x0: tuple | None = None  # fixed initial inputs (basins), overrides the noise

    def name(self) -> str:
        base = f"L{self.left}-R{self.right}-e{self.level:g}-n{self.episodes}"
        return base if self.x0 is None else base + "-x" + hashlib.sha256(np.asarray(self.x0).tobytes()).hexdigest()[:12]


def initial_inputs(seed: int, gkey: int, cond: Condition) -> np.ndarray:
    """(episodes, 12) initial inputs of one condition: X_INIT + U(-e, e), from (seed, genome,
    condition) only; e = 0 is the single noiseless run."""
    if cond.x0 is not None:
        return np.tile(np.asarray(cond.x0, dtype=np.float64), (cond.episodes, 1))
    if cond.level == 0:
        return np.full((cond.episodes, N_IN), X_INIT)
    tag = zlib.crc32(f"{cond.left}/{cond.right}/{cond.level!r}".encode())
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), gkey & 0xFFFFFFFF, gkey >> 32, tag]))
    return X_INIT + rng.uniform(-cond.level, cond.level, size=(cond.episodes, N_IN))


class Cache:
    """One small .npz per condition: its judgments."""

    def __init__(self, root: Path | None, seed: int, spec: RunSpec):
        self.root = None if root is None else Path(root)
        blob = json.dumps({"seed": seed, "params": to_mapping(spec.model), "maze": spec.maze.text}, sort_keys=True)
        self.salt = hashlib.sha256(blob.encode()).hexdigest()[:12]

    def path(self, gkey: int, cond: Condition) -> Path | None:
        if self.root is None:
            return None
        return self.root / f"{gkey:016x}" / f"{self.salt}-{cond.name()}.npz"

    def get(self, gkey: int, cond: Condition) -> np.ndarray | None:
        p = self.path(gkey, cond)
        if p is None or not p.exists():
            return None
        try:
            with np.load(p) as z:
                j = z["judgment"]
            return j if j.shape == (cond.episodes,) else None
        except (OSError, ValueError, KeyError, EOFError):
            return None  # a torn file from an interrupted write: compute again

    def put(self, gkey: int, cond: Condition, judgment: np.ndarray) -> None:
        p = self.path(gkey, cond)
        if p is None:
            return
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + f".tmp{os.getpid()}")
        with open(tmp, "wb") as fh:
            np.savez(fh, judgment=judgment.astype(np.int8))
        os.replace(tmp, p)


class Sweeper:
    """Runs conditions in the maze and with the model parameters of `spec`, through the pool
    client: on a PoolServer, or in this process (`server=None`)."""

    def __init__(self, genomes: np.ndarray, seed: int = 0, spec: RunSpec = RunSpec(),
                 cache_dir: Path | None = None, server=None, progress=None, names: list[str] | None = None):
        self.genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        self.keys = [genome_key(g) for g in self.genomes]
        self.seed, self.spec = seed, spec
        self.maze = spec.maze.load()
        self.positions = self.maze.positions
        self.cache = Cache(cache_dir, seed, spec)
        self.client = pool_client(server)
        self.progress = progress
        self.job = server.job if server is not None else f"sweep-{uuid.uuid4().hex[:8]}"
        self.episodes_run = 0
        self.agent_steps = 0
        self.names = names  # the genomes' names, for the progress line

    def judgments(self, conds: list[Condition], label: str = "sweep", detail: str = "") -> list[np.ndarray]:
        """The judgments (0 none, 1 left, 2 right) of every episode of every condition; `label`
        names the sweep (and its stream), `detail` what its progress line adds."""
        out: list[np.ndarray | None] = [self.cache.get(self.keys[c.genome], c) for c in conds]
        todo = [i for i, j in enumerate(out) if j is None]
        if todo:
            sizes = [conds[i].episodes for i in todo]
            x0 = np.concatenate([initial_inputs(self.seed, self.keys[conds[i].genome], conds[i]) for i in todo])
            gi, left, right = (np.repeat([getattr(conds[i], f) for i in todo], sizes)
                               for f in ("genome", "left", "right"))
            work = EpisodeWork(EpisodesPayload(self.genomes, gi, left, right, x0, self.spec.model, self.spec.maze.text))

            def finished(k, rows):  # a condition is in: cached at once, so a stopped sweep keeps it
                i = todo[k]
                out[i] = rows["judgment"].copy()
                self.cache.put(self.keys[conds[i].genome], conds[i], out[i])

            who = {c.genome for c in conds}
            shown = f"{label}{detail}, {self.names[who.pop()]}" if self.names and len(who) == 1 else label + detail
            progress = None if self.progress is None else lambda done, n: self.progress(shown, done, n)
            sub = self.client.run(work, f"sweep-{label}", parts=sizes, part_done=finished, progress=progress)
            self.agent_steps += sub.agent_steps
            self.episodes_run += len(gi)
        return out  # type: ignore[return-value]


def probabilities(judgments: list[np.ndarray]) -> np.ndarray:
    """(len, 3) P(none), P(left), P(right) of each condition."""
    k = len(JUDGMENTS)
    return np.array([np.bincount(j, minlength=k)[:k] / max(1, len(j)) for j in judgments])


# ------------------------------------------------------------------------------ sweeps

def _episodes(level: float, n: int) -> int:
    return 1 if level == 0 else n


def sweep_default(r: Sweeper, g: int, levels=LEVELS, episodes: int = 100) -> np.ndarray:
    """(levels, 3): judgment probabilities with no token (Fig. 5)."""
    conds = [Condition(g, 0, 0, float(e), _episodes(e, episodes)) for e in levels]
    return probabilities(r.judgments(conds, "default"))


def sweep_single(r: Sweeper, g: int, levels=LEVELS, episodes: int = 100) -> np.ndarray:
    """(2 tasks, levels, positions, 3): task 1 (token L) and task 2 (token R) at every
    Position of the maze (Fig. 6)."""
    positions = r.positions
    conds = [Condition(g, p if t == 0 else 0, p if t == 1 else 0, float(e), _episodes(e, episodes))
             for t in range(2) for e in levels for p in range(1, positions + 1)]
    return probabilities(r.judgments(conds, "single")).reshape(2, len(levels), positions, 3)


def sweep_task3(r: Sweeper, g: int, levels=LEVELS, episodes: int = 100) -> np.ndarray:
    """(levels, positions L, positions R, 3): both tokens, every pair (Figs. 7 and 9)."""
    positions = r.positions
    conds = [Condition(g, pl, pr, float(e), _episodes(e, episodes))
             for e in levels for pl in range(1, positions + 1) for pr in range(1, positions + 1)]
    return probabilities(r.judgments(conds, "task3")).reshape(len(levels), positions, positions, 3)


def sweep_basin(r: Sweeper, g: int, task: int, left: int, right: int, inputs=(0, 1), grid: int = 41) -> dict:
    """Judgment over a grid of initial values 0.5 + e1, 0.5 + e2 of two inputs (Fig. 8)."""
    i, j = inputs
    if not (0 <= i < N_IN and 0 <= j < N_IN and i != j):
        raise ValueError(f"--inputs needs two different input indices in 0..{N_IN - 1}")
    e = np.linspace(-X_INIT, X_INIT, grid)
    left = left if task in (1, 3) else 0
    right = right if task in (2, 3) else 0
    conds = []
    for e2 in e:
        for e1 in e:
            x = np.full(N_IN, X_INIT)
            x[i] += e1
            x[j] += e2
            conds.append(Condition(g, left, right, 0.0, 1, tuple(x)))
    where = f" L={left} R={right}" if task == 3 else f" task {task} at {left or right}"
    judg = np.array([j_[0] for j_ in r.judgments(conds, "basin", where)]).reshape(grid, grid)
    return {"e1": e, "e2": e, "judgment": judg, "inputs": (i, j), "task": task, "left": left, "right": right}
