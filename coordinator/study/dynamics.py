"""What an agent's episodes look like step by step, for claims C11 and C13 (docs/REPLICATION.md):
its motor outputs in the default condition, and in task 1 at every Position the identity of its
motor choices after it first perceives the token and of its whole trajectory.

A handful of traced episodes per agent, run in this process by the one kernel
(`common.model.evaluate.trace_episode`); the classification of the outputs (`motor_class`) is
the rule of claim C13, written once here.
"""
from __future__ import annotations

import hashlib

import numpy as np

from common.model.maze import NO_TOKEN

WINDOW = (10, 40)  # steps of the climb whose outputs are classified (inclusive, counted from 0)
MIN_LAST = 30  # an episode that ends before this step is "neither"
FIXED_STD = 0.005  # a fixed point: every output's standard deviation over the window at most this
PERIODS = range(2, 11)  # the periods tried
PERIOD_TOL = 0.05  # |o(t) - o(t - p)| at most this fraction of the largest output range
NEVER = -1  # "after first sight" of an episode that never perceives its token: unlike any other
FIRST_STEPS = 6  # C11 (readings rules): the motor choices of this many steps from first sight; the
# shortest climb from first sight to the crossbar's top row in the 3-wide, climb-60 mazes (a token
# at Position 1, rows 5-6, is first in view from row 7; six moves up reach row 1)


def _id(a) -> int:
    return int.from_bytes(hashlib.sha256(np.ascontiguousarray(a).tobytes()).digest()[:7], "little")


def _first_sight(positions: np.ndarray, cells) -> int | None:
    """The first step whose window (at the step's starting cell) holds a token cell."""
    for t, (r, c) in enumerate(positions[:-1]):
        if any(abs(r - a) <= 1 and abs(c - b) <= 1 for a, b in cells):
            return t
    return None


def agent_dynamics(genome: np.ndarray, spec) -> dict:
    """motor: (t_max, 3) default-condition outputs (NaN past the episode's end); after, first,
    whole: (P,) ids of task 1's motor choices from first sight to the end, of those in the
    FIRST_STEPS steps from first sight, and of its whole trajectory, at each Position (equal ids:
    equal sequences)."""
    from common.model.evaluate import trace_episode  # the compiled kernel: loaded when a run is traced

    maze, params = spec.maze.load(), spec.model
    d = trace_episode(genome, NO_TOKEN, NO_TOKEN, maze=maze, params=params)
    motor = np.full((params.t_max, 3), np.nan)
    motor[:d["steps"]] = d["motor"]
    after = np.zeros(maze.positions, np.int64)
    first = np.zeros(maze.positions, np.int64)
    whole = np.zeros(maze.positions, np.int64)
    for k, p in enumerate(range(1, maze.positions + 1)):
        e = trace_episode(genome, p, NO_TOKEN, maze=maze, params=params)
        pos = np.asarray(e["positions"], np.int64)
        choices = np.argmax(np.asarray(e["motor"], np.float64).reshape(-1, 3), axis=1).astype(np.int8)
        t = _first_sight(pos, maze.token_cells("L", p))
        after[k] = NEVER - k if t is None else _id(choices[t:])
        first[k] = NEVER - k if t is None else _id(choices[t:t + FIRST_STEPS])
        whole[k] = _id(pos)
    return {"motor": motor, "after": after, "first": first, "whole": whole}


def motor_class(motor: np.ndarray) -> tuple[str, int]:
    """("fixed", 0), ("periodic", p) or ("neither", 0) of the outputs over WINDOW (rule C13)."""
    m = np.asarray(motor, np.float64)
    steps = int(np.isfinite(m[:, 0]).sum())
    if steps - 1 < MIN_LAST:
        return "neither", 0
    w = m[WINDOW[0]:min(WINDOW[1], steps - 1) + 1]
    if (w.std(axis=0) <= FIXED_STD).all():
        return "fixed", 0
    tol = PERIOD_TOL * float((w.max(axis=0) - w.min(axis=0)).max())
    for p in PERIODS:
        if p < len(w) and (np.abs(w[p:] - w[:-p]) <= tol).all():
            return "periodic", p
    return "neither", 0


def same_share(ids: np.ndarray) -> float:
    """The largest fraction of Positions sharing one id."""
    _, counts = np.unique(np.asarray(ids), return_counts=True)
    return float(counts.max() / len(ids)) if len(ids) else 0.0
