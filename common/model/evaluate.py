"""Evaluation in layers (gymnax style): a batch of episodes, one traced episode, a population.

Everything here is a pure function of (genomes, maze, arrangements, initial inputs, parameters):
no I/O, no global state, no randomness.  All three layers run the one compiled core of
`kernel.py`.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import kernel
from .constants import CRASH_COUNTS, GATES, JUDGMENTS, SEEN_L, SEEN_R, X_INIT
from .genome import N_IN, check_genomes
from .maze import NO_TOKEN, Maze, builtin_maze
from .params import MAX_POSITIONS, MAX_TRIALS, ModelParams, totals


def maze_arrays(maze: Maze | None) -> kernel.MazeArrays:
    """The kernel's arrays of `maze` (None: the built-in maze, built once)."""
    return _default_arrays() if maze is None else _arrays(maze)


@lru_cache(maxsize=1)
def _default_arrays() -> kernel.MazeArrays:
    return _arrays(builtin_maze())


def _arrays(maze: Maze) -> kernel.MazeArrays:
    off, cnt = maze.offsets_array()
    return kernel.MazeArrays(maze.wall_codes(), maze.end_map(), int(maze.start[0]), int(maze.start[1]),
                             off, cnt, int(maze.anchor[0]), int(maze.anchor[1]), int(maze.positions))


def _m(maze) -> kernel.MazeArrays:
    return maze if isinstance(maze, kernel.MazeArrays) else maze_arrays(maze)


def _net(p: ModelParams) -> kernel.Net:
    return kernel.Net(int(p.t_max), float(p.beta), float(p.mu), CRASH_COUNTS.index(p.crashes))


def _points(p: ModelParams) -> np.ndarray:
    return np.array([p.perceive_points, p.goal_points, p.crash_points], dtype=np.int64)


@dataclass
class EpisodeResults:
    judgment: np.ndarray  # int8: NONE, LEFT, RIGHT
    steps: np.ndarray
    crashes: np.ndarray
    perceived: np.ndarray  # int8: SEEN_L | SEEN_R
    agent_steps: int  # the episodes' steps
    simulated: int = 0  # the agent-steps computed: fewer where episodes shared a prefix


def evaluate_episodes(genomes, genome_index, left, right, x0=None, maze: Maze | kernel.MazeArrays | None = None,
                     params: ModelParams = ModelParams(), share: bool = True) -> EpisodeResults:
    """Run the given episodes: episode e uses genome genomes[genome_index[e]], token L at
    Position left[e] and token R at right[e] (0 = absent), initial inputs x0[e] (default 0.5).
    Consecutive episodes of one genome and one initial input share their steps before a token
    is in view (`share`; the outcomes are the same either way)."""
    genomes = check_genomes(genomes, "genomes")
    gi = np.array(genome_index, dtype=np.int64).reshape(-1)
    n = gi.shape[0]
    lp = np.array(np.broadcast_to(left, (n,)), dtype=np.int64)
    rp = np.array(np.broadcast_to(right, (n,)), dtype=np.int64)
    x0 = np.full((n, N_IN), X_INIT) if x0 is None else np.array(np.broadcast_to(x0, (n, N_IN)), dtype=np.float64)
    m = _m(maze)
    if n and (gi.min() < 0 or gi.max() >= genomes.shape[0]):
        raise ValueError("episode genome index out of range")
    for name, p in (("left", lp), ("right", rp)):
        if n and (p.min() < 0 or p.max() > m.positions):
            raise ValueError(f"{name} token Position outside 0..{m.positions}")
    if not np.isfinite(x0).all():
        raise ValueError("initial inputs must be finite")
    out = kernel.outcomes(n)
    total, simulated = kernel.run_episodes(genomes, kernel.Episodes(gi, lp, rp, x0), n, m, _net(params), out, share)
    return EpisodeResults(out.judgment, out.steps, out.crashes, out.perceived, int(total), int(simulated))


def trace_episode(genome, left: int = NO_TOKEN, right: int = NO_TOKEN, x0=None,
                  maze: Maze | None = None, params: ModelParams = ModelParams()) -> dict:
    """One episode with its path and motor outputs (the shape of `coordinator trace --json`)."""
    g = check_genomes(genome)[0]
    m = maze_arrays(maze)
    for name, p in (("left", left), ("right", right)):
        if not 0 <= p <= m.positions:
            raise ValueError(f"{name} token Position {p} outside 1..{m.positions}")
    x = np.full(N_IN, X_INIT) if x0 is None else np.asarray(x0, dtype=np.float64)
    if x.shape != (N_IN,) or not np.isfinite(x).all():
        raise ValueError(f"the initial input needs {N_IN} finite values")
    trace = kernel.Trace(np.zeros((params.t_max + 1, 2), dtype=np.int64), np.zeros((params.t_max, 3)))
    judg, steps, crashes, seen = kernel.run_traced(g, int(left), int(right), x, m, _net(params), trace)
    return {
        "judgment": JUDGMENTS[judg],
        "steps": steps,
        "crashes": crashes,
        "perceived": {"L": bool(seen & SEEN_L), "R": bool(seen & SEEN_R)},
        "positions": trace.pos[: steps + 1].tolist(),
        "motor": trace.motor[:steps].tolist(),
    }


# ------------------------------------------------------------------------------ population

def check_arrangements(arr: dict, positions: int = 30, trials: int | None = None, genomes: int | None = None) -> dict:
    """Validate {"task1": [P..], "task2": [P..], "task3": [[PL, PR]..]} and return int arrays.
    With `genomes` = N, integer arrays with a leading axis of N (one set per genome: (N, k) and
    (N, k, 2)) are accepted too."""
    if not isinstance(arr, dict):
        raise ValueError("arrangements must be an object with keys task1, task2, task3")
    unknown = set(arr) - {"task1", "task2", "task3"}
    if unknown:
        raise ValueError(f"unknown arrangement keys: {', '.join(sorted(map(str, unknown)))}")
    out = {}
    for key, shape in (("task1", 1), ("task2", 1), ("task3", 2)):
        if key not in arr:
            raise ValueError(f"arrangements lack {key}")
        raw = arr[key]
        own = isinstance(raw, np.ndarray) and genomes is not None and raw.ndim == shape + 1 and \
            raw.shape[0] == genomes and raw.dtype.kind in "iu"
        if own:
            a = raw.astype(np.int64)
            one = a.reshape((-1,) + a.shape[2:]) if genomes else a.reshape((0,) * shape)
        elif isinstance(raw, np.ndarray) and raw.dtype.kind in "iu" and raw.ndim == shape:
            a = one = raw.astype(np.int64)
        else:
            a = one = _positions(raw, key, shape)
        if a.size == 0 and not own:
            a = one = a.reshape((0,) if shape == 1 else (0, 2))
        if (shape == 1 and one.ndim != 1) or (shape == 2 and (one.ndim != 2 or one.shape[1] != 2)):
            raise ValueError(f"{key} must be a list of " + ("Positions" if shape == 1 else "[PL, PR] pairs"))
        k = a.shape[1] if own else len(a)
        if k > MAX_TRIALS:
            raise ValueError(f"{key} has {k} arrangements, more than {MAX_TRIALS}")
        if a.size and (a.min() < 1 or a.max() > positions):
            raise ValueError(f"{key} Positions must lie in 1..{positions}")
        if trials is not None and k != trials:
            raise ValueError(f"{key} needs {trials} arrangements, got {k}")
        out[key] = a
    return out


def _positions(raw, key: str, shape: int) -> np.ndarray:
    """Integer Positions from JSON-like data: a list of whole numbers (task 1, 2) or of
    [PL, PR] pairs (task 3); 1.7 is refused, not rounded, and so is any other nesting."""
    def position(v):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= MAX_POSITIONS:
            raise ValueError(f"{key} must hold whole-number Positions in 1..{MAX_POSITIONS}, got {v!r}")
        return int(v)

    what = "Positions" if shape == 1 else "[PL, PR] pairs"
    if not isinstance(raw, (list, tuple, np.ndarray)):
        raise ValueError(f"{key} must be a list of {what}")
    if len(raw) > MAX_TRIALS:
        raise ValueError(f"{key} has more than {MAX_TRIALS} arrangements")
    if shape == 1:
        return np.array([position(v) for v in raw], dtype=np.int64)
    pairs = []
    for v in raw:
        if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != 2:
            raise ValueError(f"{key} must be a list of {what}, got {v!r}")
        pairs.append([position(v[0]), position(v[1])])
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


@dataclass
class PopulationScores:
    scores: np.ndarray  # int64 (N, 4): task1, task2, task3, total
    agent_steps: int  # the episodes' steps
    simulated: int  # the agent-steps computed: a genome's trials share their steps before a token is in view


def evaluate_population(genomes, arrangements: dict, maze: Maze | kernel.MazeArrays | None = None,
                        params: ModelParams = ModelParams(), share: bool = True) -> tuple[np.ndarray, int]:
    """Scores of every genome on the three tasks: int64 (N, 4) = task1, task2, task3, total,
    and the agent-steps of the episodes.  Task 3 runs only for genomes through the gate."""
    r = score_population(genomes, arrangements, maze, params, share)
    return r.scores, r.agent_steps


def score_population(genomes, arrangements: dict, maze: Maze | kernel.MazeArrays | None = None,
                     params: ModelParams = ModelParams(), share: bool = True) -> PopulationScores:
    """`evaluate_population` with the agent-steps simulated too."""
    genomes = check_genomes(genomes, "genomes")
    m = _m(maze)
    n = genomes.shape[0]
    arr = check_arrangements(arrangements, m.positions, genomes=n)
    # every genome's own sets: (n, k1), (n, k2), (n, k3, 2); a shared set is the same for each
    t1, t2 = (np.broadcast_to(arr[k], (n, arr[k].shape[-1])) for k in ("task1", "task2"))
    t3 = np.broadcast_to(arr["task3"], (n,) + arr["task3"].shape[-2:])
    k1, k2, k3 = t1.shape[1], t2.shape[1], t3.shape[1]
    k12 = k1 + k2
    if k12 == 0:
        raise ValueError("tasks 1 and 2 need at least one arrangement")
    scores = np.zeros((n, 4), dtype=np.int64)
    if n == 0:
        return PopulationScores(scores, 0, 0)
    # tasks 1 and 2 of every genome; the kernel appends task 3 for genomes through the gate
    cap = n * (k12 + k3)
    gi = np.zeros(cap, dtype=np.int64)
    left = np.zeros(cap, dtype=np.int64)
    right = np.zeros(cap, dtype=np.int64)
    gi[: n * k12] = np.repeat(np.arange(n), k12)
    left[: n * k12] = np.concatenate([t1, np.zeros((n, k2), np.int64)], axis=1).ravel()
    right[: n * k12] = np.concatenate([np.zeros((n, k1), np.int64), t2], axis=1).ravel()
    eps = kernel.Episodes(gi, left, right, np.full((cap, N_IN), X_INIT))
    gate = kernel.Gate(k1, k2, np.ascontiguousarray(t3[:, :, 0]), np.ascontiguousarray(t3[:, :, 1]), _points(params),
                       GATES.index(params.gate))
    task_scores = np.zeros((n, 3), dtype=np.int64)
    total, _, simulated = kernel.run_population(genomes, eps, m, _net(params), gate, kernel.outcomes(cap), task_scores,
                                                share)
    scores[:, :3] = task_scores
    scores[:, 3] = totals(task_scores)
    return PopulationScores(scores, int(total), int(simulated))
