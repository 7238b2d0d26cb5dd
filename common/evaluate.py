"""Evaluation in layers (gymnax style): a batch of episodes, one traced episode, a population.

Everything here is a pure function of (genomes, maze, arrangements, initial inputs): no I/O, no
global state, no randomness.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernel
from .genome import GENOME_LEN, check_genomes
from .maze import NO_TOKEN, Maze, default_maze

JUDGMENTS = kernel.JUDGMENTS  # index: 0 none, 1 left, 2 right
X_INIT = 0.5  # every initial input [paper]


@dataclass(frozen=True)
class ModelParams:
    """The numbers of spec sections 4 and 6 that a run may change."""

    beta: float = 1.0  # sigmoid nonlinearity [paper]
    mu: float = 0.3  # sensory mixing h' = (1 - mu) s + mu h [paper]
    t_max: int = 500  # steps per episode [paper]
    trials: int = 10  # trials per task [paper]
    perceive_points: int = 50  # per trial, token perceived (task 3: both) [paper]
    goal_points: int = 100  # per trial, ending at a correct end [paper]
    crash_points: int = -5  # per crash [paper]

    def __post_init__(self):
        if not (np.isfinite(self.beta) and np.isfinite(self.mu)):
            raise ValueError("beta and mu must be finite numbers")
        if self.t_max < 1 or self.trials < 1:
            raise ValueError("t_max and trials must be at least 1")


@dataclass(frozen=True)
class MazeArrays:
    """The maze as the kernel's arrays (built once per maze)."""

    wallcode: np.ndarray
    endmap: np.ndarray
    start: tuple
    tok_off: np.ndarray
    tok_cnt: np.ndarray
    anchor: tuple
    positions: int

    @classmethod
    def of(cls, maze: Maze) -> "MazeArrays":
        off, cnt = maze.offsets_array()
        return cls(maze.wall_codes(), maze.end_map(), tuple(maze.start), off, cnt,
                   tuple(maze.anchor), maze.positions)


_DEFAULT: dict = {}


def maze_arrays(maze: Maze | None) -> MazeArrays:
    if maze is None:
        if "m" not in _DEFAULT:
            _DEFAULT["m"] = MazeArrays.of(default_maze())
        return _DEFAULT["m"]
    return MazeArrays.of(maze)


@dataclass
class EpisodeResults:
    judgment: np.ndarray  # int8: 0 none, 1 left, 2 right
    steps: np.ndarray
    crashes: np.ndarray
    perceived: np.ndarray  # int8: bit 0 token L, bit 1 token R
    agent_steps: int


def run_episodes(genomes, genome_index, left, right, x0=None, maze: Maze | MazeArrays | None = None,
                 params: ModelParams = ModelParams()) -> EpisodeResults:
    """Run a batch of episodes: episode e uses genome genomes[genome_index[e]], token L at
    Position left[e] and token R at right[e] (0 = absent), initial inputs x0[e] (default 0.5)."""
    genomes = check_genomes(genomes, "genomes")
    # fresh writable copies: the kernel may append episodes to these arrays
    gi = np.array(genome_index, dtype=np.int64).reshape(-1)
    n = gi.shape[0]
    lp = np.array(np.broadcast_to(left, (n,)), dtype=np.int64)
    rp = np.array(np.broadcast_to(right, (n,)), dtype=np.int64)
    x0 = np.full((n, 12), X_INIT) if x0 is None else np.array(np.broadcast_to(x0, (n, 12)), dtype=np.float64)
    m = maze if isinstance(maze, MazeArrays) else maze_arrays(maze)
    if n and (gi.min() < 0 or gi.max() >= genomes.shape[0]):
        raise ValueError("episode genome index out of range")
    for name, p in (("left", lp), ("right", rp)):
        if n and (p.min() < 0 or p.max() > m.positions):
            raise ValueError(f"{name} token Position outside 0..{m.positions}")
    if not np.isfinite(x0).all():
        raise ValueError("initial inputs must be finite")
    judg = np.zeros(n, dtype=np.int8)
    steps = np.zeros(n, dtype=np.int64)
    crashes = np.zeros(n, dtype=np.int64)
    perc = np.zeros(n, dtype=np.int8)
    total, _ = kernel.run_batch(genomes, gi, lp, rp, x0, n, m.wallcode, m.endmap, m.start[0], m.start[1],
                                m.tok_off, m.tok_cnt, m.anchor[0], m.anchor[1], params.t_max,
                                float(params.beta), float(params.mu), judg, steps, crashes, perc,
                                0, 0, _NO_PAIRS, _NO_PAIRS, _points(params))
    return EpisodeResults(judg, steps, crashes, perc, int(total))


_NO_PAIRS = np.zeros(0, dtype=np.int64)


def _points(p: "ModelParams") -> np.ndarray:
    return np.array([p.perceive_points, p.goal_points, p.crash_points], dtype=np.int64)


def trace_episode(genome, left: int = NO_TOKEN, right: int = NO_TOKEN, x0=None,
                  maze: Maze | None = None, params: ModelParams = ModelParams()) -> dict:
    """One episode with its path and motor outputs (the shape of `coordinator trace --json`)."""
    g = check_genomes(genome)[0]
    m = maze_arrays(maze)
    for name, p in (("left", left), ("right", right)):
        if not 0 <= p <= m.positions:
            raise ValueError(f"{name} token Position {p} outside 1..{m.positions}")
    x = np.full(12, X_INIT) if x0 is None else np.asarray(x0, dtype=np.float64)
    if x.shape != (12,) or not np.isfinite(x).all():
        raise ValueError("the initial input needs 12 finite values")
    pos = np.zeros((params.t_max + 1, 2), dtype=np.int64)
    motor = np.zeros((params.t_max, 3))
    judg, steps, crashes, seen = kernel.run_traced(
        g, int(left), int(right), x, m.wallcode, m.endmap, m.start[0], m.start[1], m.tok_off,
        m.tok_cnt, m.anchor[0], m.anchor[1], params.t_max, float(params.beta), float(params.mu),
        pos, motor)
    return {
        "judgment": JUDGMENTS[judg],
        "steps": int(steps),
        "crashes": int(crashes),
        "perceived": {"L": bool(seen & 1), "R": bool(seen & 2)},
        "positions": pos[: steps + 1].tolist(),
        "motor": motor[:steps].tolist(),
    }


# ------------------------------------------------------------------------------ scoring

def trial_scores(task: int, res: EpisodeResults, params: ModelParams = ModelParams()) -> np.ndarray:
    """Per-episode score of spec section 6 for episodes of `task` (1, 2 or 3)."""
    need = {1: 1, 2: 2, 3: 3}[task]
    perceived = (res.perceived & need) == need
    correct = {1: res.judgment == 1, 2: res.judgment == 2, 3: res.judgment != 0}[task]
    return (params.perceive_points * perceived + params.goal_points * correct
            + params.crash_points * res.crashes).astype(np.int64)


def check_arrangements(arr: dict, positions: int = 30, trials: int | None = None) -> dict:
    """Validate {"task1": [P..], "task2": [P..], "task3": [[PL, PR]..]} and return int arrays."""
    if not isinstance(arr, dict):
        raise ValueError("arrangements must be an object with keys task1, task2, task3")
    unknown = set(arr) - {"task1", "task2", "task3"}
    if unknown:
        raise ValueError(f"unknown arrangement keys: {', '.join(sorted(unknown))}")
    out = {}
    for key, shape in (("task1", 1), ("task2", 1), ("task3", 2)):
        if key not in arr:
            raise ValueError(f"arrangements lack {key}")
        try:
            a = np.asarray(arr[key], dtype=np.int64)
        except (TypeError, ValueError):
            raise ValueError(f"{key} must hold integer Positions") from None
        if a.size == 0:
            a = a.reshape((0,) if shape == 1 else (0, 2))
        if (shape == 1 and a.ndim != 1) or (shape == 2 and (a.ndim != 2 or a.shape[1] != 2)):
            raise ValueError(f"{key} must be a list of " + ("Positions" if shape == 1 else "[PL, PR] pairs"))
        if a.size and (a.min() < 1 or a.max() > positions):
            raise ValueError(f"{key} Positions must lie in 1..{positions}")
        if trials is not None and len(a) != trials:
            raise ValueError(f"{key} needs {trials} arrangements, got {len(a)}")
        out[key] = a
    return out


def evaluate_population(genomes, arrangements: dict, maze: Maze | MazeArrays | None = None,
                        params: ModelParams = ModelParams()) -> tuple[np.ndarray, int]:
    """Scores of every genome on the three tasks: int64 (N, 4) = task1, task2, task3, total,
    and the agent-steps simulated.  Task 3 runs only for genomes with task1 > 0 and task2 > 0."""
    genomes = check_genomes(genomes, "genomes")
    m = maze if isinstance(maze, MazeArrays) else maze_arrays(maze)
    arr = check_arrangements(arrangements, m.positions)
    n = genomes.shape[0]
    t1, t2, t3 = arr["task1"], arr["task2"], arr["task3"]
    k1, k2, k3 = len(t1), len(t2), len(t3)
    k12 = k1 + k2
    scores = np.zeros((n, 4), dtype=np.int64)
    if k12 == 0:
        raise ValueError("tasks 1 and 2 need at least one arrangement")
    if n == 0:
        return scores, 0
    # tasks 1 and 2 of every genome; the kernel appends task 3 for genomes through the gate
    cap = n * (k12 + k3)
    gi = np.zeros(cap, dtype=np.int64)
    left = np.zeros(cap, dtype=np.int64)
    right = np.zeros(cap, dtype=np.int64)
    gi[: n * k12] = np.repeat(np.arange(n), k12)
    left[: n * k12] = np.tile(np.concatenate([t1, np.zeros(k2, np.int64)]), n)
    right[: n * k12] = np.tile(np.concatenate([np.zeros(k1, np.int64), t2]), n)
    x0 = np.full((cap, 12), X_INIT)
    judg = np.zeros(cap, dtype=np.int8)
    steps = np.zeros(cap, dtype=np.int64)
    crashes = np.zeros(cap, dtype=np.int64)
    perc = np.zeros(cap, dtype=np.int8)
    total, n_ep = kernel.run_batch(genomes, gi, left, right, x0, n * k12, m.wallcode, m.endmap, m.start[0],
                                   m.start[1], m.tok_off, m.tok_cnt, m.anchor[0], m.anchor[1], params.t_max,
                                   float(params.beta), float(params.mu), judg, steps, crashes, perc,
                                   k1, k2, np.ascontiguousarray(t3[:, 0]), np.ascontiguousarray(t3[:, 1]),
                                   _points(params))
    res = EpisodeResults(judg[:n_ep], steps[:n_ep], crashes[:n_ep], perc[:n_ep], int(total))
    first = n * k12
    is_t1 = np.tile(np.r_[np.ones(k1, bool), np.zeros(k2, bool)], n)
    head = EpisodeResults(res.judgment[:first], res.steps[:first], res.crashes[:first], res.perceived[:first], 0)
    per = np.where(is_t1, trial_scores(1, head, params), trial_scores(2, head, params)).reshape(n, k12)
    scores[:, 0] = per[:, :k1].sum(axis=1)
    scores[:, 1] = per[:, k1:].sum(axis=1)
    if n_ep > first:
        tail = EpisodeResults(res.judgment[first:], res.steps[first:], res.crashes[first:], res.perceived[first:], 0)
        np.add.at(scores[:, 2], gi[first:n_ep], trial_scores(3, tail, params))
    gated = (scores[:, 0] > 0) & (scores[:, 1] > 0)
    assert n_ep - first == gated.sum() * k3, "task 3 ran for exactly the gated genomes"
    scores[:, 3] = scores[:, :3].sum(axis=1)
    return scores, int(total)


assert GENOME_LEN == 360
