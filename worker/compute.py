"""What a worker does with one item: a pure function of the item (no state between items
except a small cache of parsed mazes)."""
from __future__ import annotations

import time
from functools import lru_cache

from common.evaluate import MazeArrays, evaluate_population, maze_arrays, run_episodes
from common.maze import parse_maze
from common.messages import WorkItem, WorkResult


@lru_cache(maxsize=8)
def _maze(text: str | None) -> MazeArrays:
    return maze_arrays(None if text is None else parse_maze(text, "item maze"))


def compute(item: WorkItem) -> WorkResult:
    """Evaluate one item.  Raises ValueError (e.g. MazeError) on an item that cannot be run."""
    t0 = time.perf_counter()
    m = _maze(item.maze)
    if item.kind == "ga":
        scores, steps = evaluate_population(item.genomes, item.arrangements, m, item.params)
        return WorkResult(job=item.job, item=item.item, kind="ga", agent_steps=steps,
                          elapsed_s=time.perf_counter() - t0, generation=item.generation, scores=scores)
    res = run_episodes(item.genomes, item.genome_index, item.left, item.right, item.x0, m, item.params)
    return WorkResult(job=item.job, item=item.item, kind="episodes", agent_steps=res.agent_steps,
                      elapsed_s=time.perf_counter() - t0, judgment=res.judgment, steps=res.steps,
                      crashes=res.crashes, perceived=res.perceived)
