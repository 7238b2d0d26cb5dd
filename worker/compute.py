"""The T-maze compute function the worker loop serves: a pure function of one item's payload
(no state between items except a small cache of parsed mazes)."""
from __future__ import annotations

from functools import lru_cache

from common.model.evaluate import evaluate_population, maze_arrays, run_episodes
from common.model.maze import parse_maze
from common.wire.tmaze import PAYLOADS, EpisodeOutcomes, GAChunk, GAScores


@lru_cache(maxsize=8)
def _maze(text: str | None):
    return maze_arrays(None if text is None else parse_maze(text, "item maze"))


def compute(kind: str, body: bytes) -> tuple[bytes, int]:
    """(result body, agent-steps) of one item.  Raises ValueError (ProtocolError, MazeError) on
    an item that cannot be run."""
    if kind not in PAYLOADS:
        raise ValueError(f"unknown payload kind {kind!r}")
    p = PAYLOADS[kind].decode(body)
    m = _maze(p.maze)
    if isinstance(p, GAChunk):
        scores, steps = evaluate_population(p.genomes, p.arrangements, m, p.params)
        return GAScores(scores).encode(), steps
    res = run_episodes(p.genomes, p.genome_index, p.left, p.right, p.x0, m, p.params)
    return EpisodeOutcomes(res.judgment, res.steps, res.crashes, res.perceived).encode(), res.agent_steps
