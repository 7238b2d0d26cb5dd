"""The T-maze compute function: a pure function of one item's payload and the blobs it names (no
state between items except a small cache of parsed mazes).  The worker loop serves it
(worker/cli.py) and the coordinator runs it in process (coordinator/inprocess.py).
`prepare` decodes and checks an item and says how many agent-steps it can take at most (its
time budget follows from it); the returned function computes it and says what it cost: the
agent-steps of its episodes, and those simulated (fewer: a genome's trials share their steps
before a token is in view)."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np

from common.evolve import offspring
from common.model.evaluate import evaluate_episodes, evaluate_population, maze_arrays, score_population
from common.model.maze import parse_maze
from common.wire.tmaze import (PAYLOADS, DrawnArrangements, EpisodeOutcomes, GAPayload, OffspringPayload, GAScores, digest,
                               genome_bytes)


@lru_cache(maxsize=8)
def _maze_arrays(text: str | None):
    return maze_arrays(None if text is None else parse_maze(text, "item maze"))


def rebuild(p: OffspringPayload, fetch) -> GAPayload:
    """The genomes an offspring item names, bred from its parents (fetched by digest); the last
    is checked against the job's digest of it."""
    if fetch is None:
        raise ValueError("an offspring item needs its job's blobs, and none can be fetched here")
    parents = p.parents_of(fetch(p.parents))
    genomes = offspring(parents, p.seed, p.generation, p.scale, p.start, p.n)
    if digest(genome_bytes(genomes[-1])) != p.last:
        raise ValueError("the genomes rebuilt from the parents differ from the job's (another numpy?)")
    return GAPayload(genomes, p.arrangements, p.params, p.maze)


def _decode(kind: str, body: bytes, fetch):
    """(payload, the maze's kernel arrays) of an item: an offspring item's genomes rebuilt (a
    GAPayload then), a GA payload's arrangements drawn where it names them (a dict then)."""
    if kind not in PAYLOADS:
        raise ValueError(f"unknown payload kind {kind!r}")
    p = PAYLOADS[kind].decode(body)
    m = _maze_arrays(p.maze)
    if isinstance(p, OffspringPayload):
        p = rebuild(p, fetch)
    if isinstance(p, GAPayload) and isinstance(p.arrangements, DrawnArrangements):
        p = GAPayload(p.genomes, p.arrangements.draw(len(p.genomes), m.positions), p.params, p.maze)
    return p, m


MIN_SHARE = 8  # genomes (or episodes) below which a piece of an item is not cut further


class Cores:
    """`n` compute threads of one process, sharing each item: the kernel runs without the GIL,
    so an item cut into pieces runs on n cores at once, the pieces taken in turn by whichever
    thread is free (no item's tail waits for another process).  Results do not depend on the
    cut: the kernel scores each genome alone and runs each episode alone (tests/test_compute.py).
    One thread: every item in one piece, on the caller's thread."""

    def __init__(self, n: int = 1):
        self.n = max(1, int(n))
        self.pool = ThreadPoolExecutor(self.n, thread_name_prefix="kernel") if self.n > 1 else None

    def cuts(self, size: int, bounds=None) -> list[int]:
        """Where to cut `size` units into about 4 pieces per thread of at least MIN_SHARE units
        each, only at `bounds` (allowed cut points, sorted) if given; [0, ..., size]."""
        pieces = min(4 * self.n, size // MIN_SHARE) if self.n > 1 else 1
        if pieces <= 1:
            return [0, size]
        want = [round(k * size / pieces) for k in range(1, pieces)]
        if bounds is not None:
            bounds = np.asarray(bounds)
            at = np.searchsorted(bounds, want)
            want = [int(bounds[a]) for a in at if a < len(bounds)]
        return sorted({0, size, *(c for c in want if 0 < c < size)})

    def map(self, fn, cuts: list[int]) -> list:
        """fn(start, end) for each piece of `cuts`, in order."""
        pieces = list(zip(cuts[:-1], cuts[1:]))
        if self.pool is None or len(pieces) == 1:
            return [fn(a, b) for a, b in pieces]
        return list(self.pool.map(lambda ab: fn(*ab), pieces))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)


ONE_CORE = Cores(1)


def _rows(arr: dict, n: int, a: int, b: int) -> dict:
    """Genomes a..b-1's arrangements: each genome's own rows, or the shared set as it is."""
    return {k: v[a:b] if v.ndim == (3 if k == "task3" else 2) and v.shape[0] == n else v for k, v in arr.items()}


def prepare(kind: str, body: bytes, fetch=None, cores: Cores = ONE_CORE):
    """(run, most agent-steps) of one item; `run()` returns (result body, agent-steps of its
    episodes, agent-steps simulated), computed on `cores`.
    `fetch(digest) -> bytes` gives the blobs of the item's job.  Raises ValueError
    (ProtocolError, MazeError) on an item that cannot be run."""
    p, m = _decode(kind, body, fetch)
    if isinstance(p, GAPayload):
        arr = p.arrangements
        n = len(p.genomes)
        trials = sum(a.shape[-2] if k == "task3" else a.shape[-1] for k, a in arr.items())

        def run_ga():
            parts = cores.map(lambda a, b: score_population(p.genomes[a:b], _rows(arr, n, a, b), m, p.params),
                              cores.cuts(n))
            scores = parts[0].scores if len(parts) == 1 else np.concatenate([r.scores for r in parts])
            return GAScores(scores).encode(), sum(r.agent_steps for r in parts), sum(r.simulated for r in parts)

        return run_ga, n * trials * p.params.t_max

    def run_given():
        gi, n = p.genome_index, len(p.genome_index)
        x0 = p.x0 if p.x0.ndim == 2 else None
        new = np.flatnonzero((gi[1:] != gi[:-1]) | ((x0[1:] != x0[:-1]).any(axis=1) if x0 is not None else False)) + 1

        def piece(a, b):
            return evaluate_episodes(p.genomes, gi[a:b], _part(p.left, n, a, b), _part(p.right, n, a, b),
                                     _part(p.x0, n, a, b), m, p.params)

        parts = cores.map(piece, cores.cuts(n, new))  # cut between groups of episodes that share a prefix
        cat = (lambda f: getattr(parts[0], f)) if len(parts) == 1 else \
            (lambda f: np.concatenate([getattr(r, f) for r in parts]))
        return EpisodeOutcomes(cat("judgment"), cat("steps"), cat("crashes"), cat("perceived")).encode(), \
            sum(r.agent_steps for r in parts), sum(r.simulated for r in parts)

    return run_given, len(p.genome_index) * p.params.t_max


def _part(v, n: int, a: int, b: int):
    """Episodes a..b-1 of a per-episode array, or a value shared by every episode as it is."""
    return v[a:b] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n else v


def compute(kind: str, body: bytes, fetch=None) -> tuple[bytes, int]:
    """(result body, agent-steps of its episodes) of one item, here and now."""
    run, _ = prepare(kind, body, fetch)
    return run()[:2]


def _ga_inputs(kind: str, body: bytes, fetch):
    """(genomes, every genome's own arrangements, maze text, params) of a GA item."""
    p, _ = _decode(kind, body, fetch)
    n = len(p.genomes)
    own = {k: np.broadcast_to(a, (n,) + a.shape[-(2 if k == "task3" else 1):]) for k, a in p.arrangements.items()}
    return p.genomes, own, p.maze, p.params


def compute_many(kind: str, bodies: list[bytes], fetch=None) -> list[bytes]:
    """The result body of each item, as `compute` gives it.  GA items of one maze, parameters
    and trial counts are scored in one kernel call (lanes full, one call's overhead): the
    kernel scores each genome alone, whatever else it runs beside."""
    if kind not in (GAPayload.kind, OffspringPayload.kind) or len(bodies) < 2:
        return [compute(kind, b, fetch)[0] for b in bodies]
    inputs = [_ga_inputs(kind, b, fetch) for b in bodies]
    g0, a0, maze, params = inputs[0]
    shapes = {k: a.shape[1:] for k, a in a0.items()}
    if any(m != maze or p != params or {k: a.shape[1:] for k, a in arr.items()} != shapes
           for _, arr, m, p in inputs):
        return [compute(kind, b, fetch)[0] for b in bodies]
    genomes = np.concatenate([g for g, _, _, _ in inputs])
    arr = {k: np.concatenate([a[k] for _, a, _, _ in inputs]) for k in a0}
    scores, _ = evaluate_population(genomes, arr, _maze_arrays(maze), params)
    ends = np.cumsum([len(g) for g, _, _, _ in inputs])
    return [GAScores(s).encode() for s in np.split(scores, ends[:-1])]
