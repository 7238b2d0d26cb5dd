"""The paper's claims, decided per run with fixed thresholds, then counted across seeds.

Each claim is a rule on one run (its history and its agents' fingerprints); a cell's verdict on
a claim is the number of runs where it holds, with a Wilson 95 % interval on the fraction.
The verdict words follow a rule fixed before any number was seen (`verdict`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.model.constants import LEFT, RIGHT

from ..spec import RunSpec

from .dynamics import FIRST_STEPS, motor_class, same_share
from .fingerprint import Fingerprint, regions

Z95 = 1.959963984540054  # the 97.5 % quantile of the standard normal


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of k successes in n trials (0, 1 for n = 0)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def verdict(k: int, n: int) -> str:
    """Stated before the numbers: "reproduced" when the interval's lower end is above 0.5,
    "not reproduced" when its upper end is below 0.5, "undecided" otherwise."""
    lo, hi = wilson(k, n)
    return "reproduced" if lo > 0.5 else ("not reproduced" if hi < 0.5 else "undecided")


@dataclass(frozen=True)
class Claim:
    id: str
    text: str  # the claim, as the paper makes it
    rule: str  # when it holds for one run


# The rules of the reconstruction study (issue 17), revised for stated reasons before any of its
# numbers were computed (docs/REPLICATION.md, "The revised rules"); the rules of the 10-seed
# paper study are kept as RULES_V1 for the page's history table.
CLAIMS = (
    Claim("C1", "evolution keeps improving to near the maximum",
          "the best total of the last generation is above generation 100's and at least 95 % of the maximum"),
    Claim("C2", "Agent 2 judges single tokens correctly", "60 of 60 single-token judgments correct without noise"),
    Claim("C3", "Agent 1 is half-trained, Position-dependent",
          "Agent 1's single-token accuracy without noise at most 0.8, and in each of tasks 1 and 2 at least two "
          "different judgments across the Positions"),
    Claim("C4", "Agent 1's side preference falls with noise",
          "P(Agent 1's noiseless default judgment) at noise 0.5 at least 0.2 below noise 0"),
    Claim("C5", "Agent 2's side preference is unchanged by noise", "the same falls by at most 0.05 for Agent 2"),
    Claim("C6", "Agent 2 follows the first token", "at least 0.9 of the unequal task-3 pairs judged by the token met first"),
    Claim("C7", "Agent 1 goes by distance in task 3",
          "Agent 1's P(left) at least 0.8 for abs(d) <= 8 and P(right) at least 0.8 for abs(d) >= 27 (noise 0)"),
    Claim("C8", "task-3 basins are convoluted",
          "a 41 x 41 basin of Agent 1 (inputs 0 and 1) at one of a fixed sample of 64 task-3 pairs (the paper's "
          "four and 60 drawn once, seed 0) has at least 3 regions"),
    Claim("C9", "Agent 1 crashes against the walls on its way (Fig. 4a)",
          "Agent 1 crashes at least once in the default condition without noise"),
    Claim("C10", "Agent 2 reaches its arm without crashing (Fig. 4b)",
          "Agent 2 crashes zero times in the default condition without noise"),
    Claim("C11", "Agent 2 shows the same pattern whenever the token is presented (Fig. 4b)",
          "at 90 % or more of the Positions of task 1, Agent 2's motor choices from the step it first perceives "
          "the token to the end are one sequence, or its whole trajectory is one (noise 0)"),
    Claim("C12", "Agent 1 is not fully evolved (Discussion)",
          "the best total of Agent 1's generation is at most 80 % of the maximum"),
    Claim("C13", "Agent 1's outputs are periodic without tokens, Agent 2's calmly stable (Fig. 4)",
          "over steps 10-40 of the default condition (noise 0) Agent 1's three motor outputs are periodic and "
          "Agent 2's at a fixed point (docs/REPLICATION.md: fixed point, period, neither)"),
)
AGENT1_CLAIMS = ("C3", "C4", "C7", "C8", "C9", "C12", "C13")  # judged under both Agent-1 rules

# The rules of the score-readings study (issue 25), fixed before its numbers (docs/REPLICATION.md,
# "The score-readings study: rules"): C1 and C11 revised for the faults the full reconstruction
# study found, every other claim as in CLAIMS.  A study file names its set (`rules`); the studies
# made before keep "reconstruction".
RULE_SETS = ("reconstruction", "readings")
REVISED = {"readings": {
    "C1": Claim("C1", "evolution keeps improving to near the maximum",
                "the best total of the last generation is above generation 1's and at least 95 % of the maximum"),
    "C11": Claim("C11", "Agent 2 shows the same pattern whenever the token is presented (Fig. 4b)",
                 f"at 90 % or more of the Positions of task 1, Agent 2's motor choices in the {FIRST_STEPS} steps "
                 "from the step it first perceives the token are one sequence, or its whole trajectory is one "
                 "(noise 0)"),
}}


def claims_of(rules: str) -> tuple[Claim, ...]:
    """The claims as rule set `rules` judges them."""
    if rules not in RULE_SETS:
        raise ValueError(f"rules must be one of {', '.join(RULE_SETS)}, got {rules!r}")
    return tuple(REVISED.get(rules, {}).get(c.id, c) for c in CLAIMS)

_PAPER = RunSpec()  # the paper's settings, those of the 10-seed study
RULES_V1 = {  # the rules of the 10-seed paper study (docs/study/), before the revision
    "C1": f"best total is the maximum ({_PAPER.model.max_total(_PAPER.ga.trials)}) in the last generation",
    "C3": "Agent 1's single-token accuracy without noise in 0.6..0.9",
    "C8": "a 41 x 41 basin of Agent 1 at one of the paper's task-3 arrangements has at least 3 regions",
    "C11": "Agent 2's task-1 episodes take the same number of steps once the token is in view: steps + Position "
           "is one value over all Positions (noise 0)",
}
IDS = tuple(c.id for c in CLAIMS)


def _distance_rule(fp: Fingerprint) -> bool:
    p = fp.positions
    pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
    d = np.abs(pr - pl)
    near, far = d <= 8, d >= 27
    if not far.any():
        return False
    return fp.task3_p(LEFT, near) >= 0.8 and fp.task3_p(RIGHT, far) >= 0.8


def two_judgments_each(fp: Fingerprint) -> bool:
    """In each of tasks 1 and 2, at least two different judgments across the Positions."""
    return all(len(np.unique(fp.single[t])) >= 2 for t in (0, 1))


SAME_SHARE = 0.9  # C11: the share of Positions with the same moves after first sight (or trajectory)


def decide(best: dict[int, int], max_total: int, fps: dict, basins: dict, dynamics: dict,
           agent1: int, agent2: int, rules: str = RULE_SETS[0]) -> dict[str, bool]:
    """Every claim for one run by rule set `rules`: `best` maps generation -> best total; fps,
    basins and dynamics are keyed by generation (basins: {(L, R): grid}); agent1 and agent2 are
    generations."""
    last = max(best)
    a1, a2 = fps[agent1], fps[agent2]
    d2 = dynamics[agent2]
    claims_of(rules)  # a known set
    readings = rules == "readings"
    if readings and d2.get("first") is None:
        raise ValueError("the readings rules' C11 needs Agent 2's first-sight choices, which this run's "
                         "fingerprints (made before them) do not hold")
    c1_from = 1 if readings else min(100, last)
    after = d2["first"] if readings else d2["after"]
    return {
        "C1": best[last] > best[c1_from] and best[last] >= 0.95 * max_total,
        "C2": a2.single_accuracy() == 1.0,
        "C3": a1.single_accuracy() <= 0.8 and two_judgments_each(a1),
        "C4": a1.preferred_fall() >= 0.2,
        "C5": a2.preferred_fall() <= 0.05,
        "C6": a2.first_token_fraction() >= 0.9,
        "C7": _distance_rule(a1),
        "C8": any(regions(b) >= 3 for b in basins.get(agent1, {}).values()),
        "C9": a1.default_crashes >= 1,
        "C10": a2.default_crashes == 0,
        "C11": same_share(after) >= SAME_SHARE or same_share(d2["whole"]) >= SAME_SHARE,
        "C12": best[agent1] <= 0.8 * max_total,
        "C13": motor_class(dynamics[agent1]["motor"])[0] == "periodic" and
               motor_class(d2["motor"])[0] == "fixed",
    }
