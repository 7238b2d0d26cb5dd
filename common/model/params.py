"""The model's parameters that a run may change (docs/MODEL.md, sections 4 and 6), and the bounds
every part obeys: the CLI refuses a setting past a bound before anything starts, and the wire
refuses a message past it.  Pure Python: the wire imports this."""
from __future__ import annotations

from dataclasses import dataclass

from common.settings import check, setting

from .constants import CRASH_COUNTS, GATES

MAX_T_MAX = 10_000  # steps per episode
MAX_TRIALS = 1_000  # trials per task
MAX_POSITIONS = 1_000  # token Positions of a maze
MAX_POINTS = 1_000_000  # |points| of one scoring rule term


@dataclass(frozen=True)
class ModelParams:
    """The numbers of one episode and its score; every worker computes with exactly these."""

    beta: float = setting(1.0, "sigmoid gain g(a) = 1 / (1 + exp(-beta a)) [paper]", lo=-1e3, hi=1e3)
    mu: float = setting(0.3, "sensory mixing h' = (1 - mu) s + mu h [paper]", lo=0.0, hi=1.0)
    t_max: int = setting(500, "steps per episode [paper]", lo=1, hi=MAX_T_MAX)
    perceive_points: int = setting(50, "points per trial whose token was perceived (task 3: both) [paper]",
                                   lo=-MAX_POINTS, hi=MAX_POINTS)
    goal_points: int = setting(100, "points per trial ending at a correct end [paper]", lo=-MAX_POINTS, hi=MAX_POINTS)
    crash_points: int = setting(-5, "points per crash [paper]", lo=-MAX_POINTS, hi=MAX_POINTS)
    gate: str = setting(GATES[0], "when task 3 is run (docs/MODEL.md section 9, 'The agent can proceed to task 3 only "
                        "if the score of task 1 and task 2 exceeds 0'): each-positive (task 1 > 0 and task 2 > 0), "
                        "sum-positive (task 1 + task 2 > 0), each-arrival (a task-1 trial ended at the left end "
                        "and a task-2 trial at the right end)", choices=GATES)
    crashes: str = setting(CRASH_COUNTS[0], "which refused moves are crashes (docs/MODEL.md section 9, 'every time "
                           "it crushes to the wall'): per-step (every one), per-contact (one not preceded by a "
                           "refused move: a run of them counts once)", choices=CRASH_COUNTS)

    def __post_init__(self):
        check(self)

    def task_range(self, trials: int) -> tuple[int, int]:
        """The lowest and highest score one task can have with `trials` trials (docs/MODEL.md
        section 6, the rule of kernel.trial_score): per trial perceive points or none, goal
        points or none, crash points for each of at most t_max crashes."""
        terms = ((0, self.perceive_points), (0, self.goal_points), (0, self.crash_points * self.most_crashes()))
        return sum(min(t) for t in terms) * trials, sum(max(t) for t in terms) * trials

    def most_crashes(self) -> int:
        """The most crashes one trial can count: every step, or every other one per contact."""
        return self.t_max if self.crashes == "per-step" else (self.t_max + 1) // 2

    def max_total(self, trials: int) -> int:
        """The best fitness there is: three tasks of `trials` trials, each perceived and correct
        without a crash (4500 for the paper's points and 10 trials)."""
        return 3 * trials * (max(0, self.perceive_points) + max(0, self.goal_points))


def totals(task_scores):
    """The fitness of each row of task scores (tasks 1, 2 and 3 on the last axis): their sum."""
    return task_scores.sum(axis=-1)
