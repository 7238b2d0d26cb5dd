"""The T-maze compute function: a pure function of one item's payload and the blobs it names (no
state between items except a small cache of parsed mazes).  The worker loop serves it
(worker/cli.py) and the coordinator runs it in process (coordinator/inprocess.py).
`prepare` decodes and checks an item and says how many agent-steps it can take at most (its
time budget follows from it); the returned function computes it and says what it cost: the
agent-steps of its episodes, and those simulated (fewer: a genome's trials share their steps
before a token is in view)."""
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


def prepare(kind: str, body: bytes, fetch=None):
    """(run, most agent-steps) of one item; `run()` returns (result body, agent-steps of its
    episodes, agent-steps simulated).
    `fetch(digest) -> bytes` gives the blobs of the item's job.  Raises ValueError
    (ProtocolError, MazeError) on an item that cannot be run."""
    p, m = _decode(kind, body, fetch)
    if isinstance(p, GAPayload):
        arr = p.arrangements
        trials = sum(a.shape[-2] if k == "task3" else a.shape[-1] for k, a in arr.items())

        def run_ga():
            r = score_population(p.genomes, arr, m, p.params)
            return GAScores(r.scores).encode(), r.agent_steps, r.simulated

        return run_ga, len(p.genomes) * trials * p.params.t_max

    def run_given():
        res = evaluate_episodes(p.genomes, p.genome_index, p.left, p.right, p.x0, m, p.params)
        return EpisodeOutcomes(res.judgment, res.steps, res.crashes, res.perceived).encode(), res.agent_steps, \
            res.simulated

    return run_given, len(p.genome_index) * p.params.t_max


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
