"""What one genome does in the single-token conditions without noise, and the class its judgments
make: one arm whatever the token (the one-sided agents of today's score), no judgment, partial,
or discriminating.  These are the first classes of a study's strategy (the fingerprint,
coordinator/study/fingerprint.py, then splits the discriminating ones by task 3); a run's
progress line names its best agent's class from `SingleTokenBatch`, a batch of 2 P + 1 episodes.
"""
from __future__ import annotations

import numpy as np

from common.model.constants import LEFT, NONE, RIGHT, X_INIT
from common.model.genome import N_IN
from common.wire.tmaze import EpisodesPayload, EpisodeWork

DISCRIMINATES = 0.95  # single-token accuracy at least this: the agent discriminates the tokens
SIDE_CLASSES = {LEFT: "always-left", RIGHT: "always-right", NONE: "no-judgment"}


def single_accuracy(single: np.ndarray) -> float:
    """Of the (2, P) judgments (task 1: token L at p, task 2: token R at p), the fraction correct."""
    return float(((single[0] == LEFT).sum() + (single[1] == RIGHT).sum()) / single.size)


def single_class(single: np.ndarray) -> str:
    """'always-left', 'always-right' or 'no-judgment' (one judgment at every Position of both
    tasks), 'partial' (accuracy below DISCRIMINATES) or 'discriminates'."""
    s = np.asarray(single).ravel()
    if (s == s[0]).all():
        return SIDE_CLASSES[int(s[0])]
    return "discriminates" if single_accuracy(single) >= DISCRIMINATES else "partial"


def single_conditions(positions: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) of the noiseless episodes without a token, then task 1 at Positions 1..P,
    then task 2 at 1..P (0: no token)."""
    pos = np.arange(1, positions + 1)
    zeros = np.zeros(positions, np.int64)
    return np.concatenate([[0], pos, zeros]).astype(np.int64), np.concatenate([[0], zeros, pos]).astype(np.int64)


class SingleTokenBatch:
    """One genome's noiseless episodes without a token, then task 1 and task 2 at every Position,
    as one batch of the pool (`submit`); `single()` the (2, P) judgments once it is in."""

    STREAM = "behaviour"

    def __init__(self, genome: np.ndarray, spec):
        p = spec.maze.load().positions
        left, right = single_conditions(p)
        genomes = np.ascontiguousarray(np.asarray(genome, dtype=np.float64)[None, :])
        x0 = np.full((len(left), N_IN), X_INIT)
        self.positions = p
        self.work = EpisodeWork(EpisodesPayload(genomes, np.zeros(len(left), np.int64), left, right, x0,
                                                spec.model, spec.maze.text))
        self.sub = None

    def submit(self, client):
        self.sub = client.submit(self.work, self.STREAM)
        return self.sub

    def single(self) -> np.ndarray:
        j = self.sub.results["judgment"]
        return j[1:].reshape(2, self.positions).astype(np.int64)
