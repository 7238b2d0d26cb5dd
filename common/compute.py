"""The T-maze compute function: a pure function of one item's payload and the blobs it names (no
state between items except a small cache of parsed mazes).  The worker loop serves it
(worker/cli.py) and the coordinator runs it in process (coordinator/inprocess.py).
`prepare` decodes and checks an item and returns its Job: independent pieces (ranges of its
genomes or episodes) that any threads may compute beside any other item's, how to combine them
into the result and what it cost (the agent-steps of its episodes, and those simulated: fewer,
as a genome's trials share their steps before a token is in view), and how many agent-steps it
can take at most (its time budget follows from it)."""
from __future__ import annotations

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


MIN_SHARE = 16  # genomes (or episodes) below which a piece of an item is not cut further


class Job:
    """One item's computation as independent pieces: `pieces` (functions, each computing one
    range of the item's genomes or episodes), `combine(their values, in order)` -> (result body,
    agent-steps of its episodes, agent-steps simulated), and `steps`, the most agent-steps it can
    take (its time budget follows from it).  Pieces may run on any threads in any order, beside
    any other item's: results do not depend on the cut (the kernel scores each genome alone and
    runs each episode alone; tests/test_compute.py)."""

    __slots__ = ("pieces", "combine", "steps")

    def __init__(self, pieces: list, combine, steps: int):
        self.pieces, self.combine, self.steps = pieces, combine, steps

    def run(self):
        """Every piece here, in order, and the item's (result body, agent-steps, simulated)."""
        return self.combine([f() for f in self.pieces])


def cuts(size: int, threads: int, bounds=None) -> list[int]:
    """Where to cut `size` units for `threads` threads: each piece half the rest per thread
    (guided: large pieces first, small ones last, so that the threads end together), of at least
    an eighth of the item per thread and MIN_SHARE units (each piece costs about 0.1 ms of
    Python), and only at `bounds` (allowed cut points, sorted) if given; one piece for one
    thread.  Returns [0, ..., size]."""
    out = [0]
    least = max(MIN_SHARE, size // (8 * threads))
    while threads > 1 and size - out[-1] > least:
        rest = size - out[-1]
        c = out[-1] + max(least, -(-rest // (2 * threads)))
        if bounds is not None:
            k = int(np.searchsorted(bounds, c))
            if k >= len(bounds):
                break
            c = int(bounds[k])
        if c >= size:
            break
        out.append(c)
    return out + [size]


def _rows(arr: dict, n: int, a: int, b: int) -> dict:
    """Genomes a..b-1's arrangements: each genome's own rows, or the shared set as it is."""
    return {k: v[a:b] if v.ndim == (3 if k == "task3" else 2) and v.shape[0] == n else v for k, v in arr.items()}


def _cat(parts: list, field: str):
    return getattr(parts[0], field) if len(parts) == 1 else np.concatenate([getattr(r, field) for r in parts])


def prepare(kind: str, body: bytes, fetch=None, threads: int = 1) -> Job:
    """The Job of one item, cut into pieces for `threads` threads.  `fetch(digest) -> bytes`
    gives the blobs of the item's job.  Raises ValueError (ProtocolError, MazeError) on an item
    that cannot be run."""
    p, m = _decode(kind, body, fetch)
    if isinstance(p, GAPayload):
        arr = p.arrangements
        n = len(p.genomes)
        trials = sum(a.shape[-2] if k == "task3" else a.shape[-1] for k, a in arr.items())
        at = cuts(n, threads)
        pieces = [lambda a=a, b=b: score_population(p.genomes[a:b], _rows(arr, n, a, b), m, p.params)
                  for a, b in zip(at[:-1], at[1:])]

        def combine_ga(parts):
            return (GAScores(_cat(parts, "scores")).encode(), sum(r.agent_steps for r in parts),
                    sum(r.simulated for r in parts))

        return Job(pieces, combine_ga, n * trials * p.params.t_max)

    gi, n = p.genome_index, len(p.genome_index)
    # one piece, or cut between the groups of episodes that share a prefix
    at = [0, n] if threads <= 1 else cuts(n, threads, np.flatnonzero(
        (gi[1:] != gi[:-1]) | (p.x0[1:] != p.x0[:-1]).any(axis=1)) + 1)
    pieces = [lambda a=a, b=b: evaluate_episodes(p.genomes, gi[a:b], p.left[a:b], p.right[a:b], p.x0[a:b], m, p.params)
              for a, b in zip(at[:-1], at[1:])]

    def combine_episodes(parts):
        return (EpisodeOutcomes(*(_cat(parts, f) for f in ("judgment", "steps", "crashes", "perceived"))).encode(),
                sum(r.agent_steps for r in parts), sum(r.simulated for r in parts))

    return Job(pieces, combine_episodes, n * p.params.t_max)


def compute(kind: str, body: bytes, fetch=None) -> tuple[bytes, int]:
    """(result body, agent-steps of its episodes) of one item, here and now."""
    return prepare(kind, body, fetch).run()[:2]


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
