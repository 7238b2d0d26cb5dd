"""Behavioural fingerprints: what a genome does without noise in every single-token and task-3
condition, and how noise moves its default judgment; the strategy class that follows from them.

A fingerprint is one batch of episodes on the pool (about 1,000 per genome): the default
condition without noise, tasks 1 and 2 at every Position, task 3 at every pair, and the default
condition at noise 0.5 over 100 episodes (noise drawn as `coordinator analyze` draws it, seed
0).  A second batch gives the Agent-1 candidates their basins of judgment at a fixed sample of
task-3 pairs (`basin_pairs`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.model.constants import LEFT, RIGHT, X_INIT
from common.model.genome import N_IN, genome_key
from common.wire.tmaze import EpisodesPayload, EpisodeWork

from ..analysis.sweeps import Condition, initial_inputs
from ..behaviour import DISCRIMINATES, single_accuracy, single_class, single_conditions
from ..pool.client import PoolClient, Submission

NOISE_LEVEL = 0.5  # the paper's highest noise level
NOISE_EPISODES = 100  # [paper]
NOISE_SEED = 0  # the default seed of `coordinator analyze`
BASIN_PAPER = ((25, 30), (23, 28), (9, 22), (21, 30))  # the paper's task-3 basins (L, R), Fig. 8d
BASIN_SAMPLE = 60  # more task-3 pairs, drawn once (docs/REPLICATION.md, rule C8)
BASIN_SAMPLE_SEED = 0
BASIN_INPUTS = (0, 1)
BASIN_GRID = 41

# Strategy classes and their thresholds (data, stated in docs/REPLICATION.md and study.html)
CLASS_RULES = {
    "discriminates": DISCRIMINATES,  # single-token accuracy at least this
    "follows-first-token": 0.9,  # of the unequal task-3 pairs, judged by the token met first
    "any-L-left": 0.9,  # task-3 P(left) at least this
}
FINGERPRINTS = "fingerprints.npz"  # in each run directory of a study
FORMAT = 2  # 2: basins at the 64-pair sample for both Agent-1 rules, agents' dynamics (older files are redone)
CLASSES = ("always-left", "always-right", "no-judgment", "partial", "follows-first-token", "any-L-left", "other")


@dataclass
class Fingerprint:
    """Noise-0 outcomes of one genome in every condition, and its default judgments at noise 0.5."""

    default: int  # judgment, no token
    default_crashes: int
    single: np.ndarray  # (2, P) judgments: task 1 (token L at p), task 2 (token R at p)
    single_steps: np.ndarray  # (2, P)
    task3: np.ndarray  # (P, P) judgments, [L - 1, R - 1]
    noisy: np.ndarray  # (3,) P(none), P(left), P(right), default condition at NOISE_LEVEL

    @property
    def positions(self) -> int:
        return self.single.shape[1]

    def single_accuracy(self) -> float:
        return single_accuracy(self.single)

    def first_token_fraction(self) -> float:
        """Of the unequal task-3 pairs, the fraction judged by the token met first (the agent
        starts at the bottom: the larger Position is met first)."""
        p = self.positions
        pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
        unequal = pl != pr
        first = np.where(pl > pr, LEFT, RIGHT)
        return float((self.task3[unequal] == first[unequal]).mean())

    def task3_p(self, judgment: int, mask=None) -> float:
        t = self.task3 if mask is None else self.task3[mask]
        return float((t == judgment).mean()) if t.size else float("nan")

    def preferred_fall(self) -> float:
        """How far P(the noiseless default judgment) falls at noise 0.5 (from 1 at noise 0)."""
        return 1.0 - float(self.noisy[self.default])

    def strategy(self) -> str:
        first = single_class(self.single)
        if first != "discriminates":
            return first
        if self.first_token_fraction() >= CLASS_RULES["follows-first-token"]:
            return "follows-first-token"
        if self.task3_p(LEFT) >= CLASS_RULES["any-L-left"]:
            return "any-L-left"
        return "other"


def _conditions(positions: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) of the noiseless episodes of one fingerprint, in order: default, task 1 at
    1..P, task 2 at 1..P, task 3 at every (L, R)."""
    p = np.arange(1, positions + 1)
    pl, pr = np.meshgrid(p, p, indexing="ij")
    single_l, single_r = single_conditions(positions)
    return (np.concatenate([single_l, pl.ravel()]).astype(np.int64),
            np.concatenate([single_r, pr.ravel()]).astype(np.int64))


def basin_inputs() -> np.ndarray:
    """(grid * grid, 12) initial inputs of a basin, as `coordinator sweep basin` builds them:
    row e2, column e1 of input BASIN_INPUTS[1] and [0]."""
    e = np.linspace(-X_INIT, X_INIT, BASIN_GRID)
    x = np.full((BASIN_GRID * BASIN_GRID, N_IN), X_INIT)
    e2, e1 = np.meshgrid(e, e, indexing="ij")
    x[:, BASIN_INPUTS[0]] += e1.ravel()
    x[:, BASIN_INPUTS[1]] += e2.ravel()
    return x


def basin_pairs(positions: int) -> list[tuple[int, int]]:
    """The task-3 pairs (L, R) whose basins are measured: the paper's four (those within the
    maze's Positions), then BASIN_SAMPLE others drawn once without replacement from the rest in
    row-major order (L, then R) with numpy's default_rng(BASIN_SAMPLE_SEED)."""
    paper = [ab for ab in BASIN_PAPER if max(ab) <= positions]
    rest = [(a, b) for a in range(1, positions + 1) for b in range(1, positions + 1) if (a, b) not in paper]
    pick = np.random.default_rng(BASIN_SAMPLE_SEED).choice(len(rest), min(BASIN_SAMPLE, len(rest)), replace=False)
    return paper + [rest[int(k)] for k in pick]


class _EpisodesBatch:
    """Episodes of some genomes as one batch of the pool (`submit`), their outcomes in
    `outcomes` (arrays in episode order) once it is in."""

    STREAM = "fingerprint"  # every measurement batch of a study: their units cost alike

    def __init__(self, genomes, gi, left, right, x0, spec):
        self.genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        gi, left, right = (np.asarray(v, dtype=np.int64) for v in (gi, left, right))
        x0 = np.asarray(x0, dtype=np.float64)
        self.work = EpisodeWork(EpisodesPayload(self.genomes, gi, left, right, x0, spec.model, spec.maze.text))
        self.sub: Submission | None = None

    def submit(self, client: PoolClient) -> Submission:
        self.sub = client.submit(self.work, self.STREAM)
        return self.sub

    @property
    def outcomes(self) -> dict:
        return self.sub.results


class FingerprintBatch(_EpisodesBatch):
    """One batch: the fingerprints of `genomes`."""

    def __init__(self, genomes: np.ndarray, spec):
        genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        self.positions = spec.maze.load().positions
        left, right = _conditions(self.positions)
        self.per = len(left) + NOISE_EPISODES
        gi, ls, rs, xs = [], [], [], []
        for g in range(len(genomes)):
            cond = Condition(g, 0, 0, NOISE_LEVEL, NOISE_EPISODES)
            noisy = initial_inputs(NOISE_SEED, genome_key(genomes[g]), cond)
            gi.append(np.full(self.per, g))
            ls.append(np.concatenate([left, np.zeros(NOISE_EPISODES, np.int64)]))
            rs.append(np.concatenate([right, np.zeros(NOISE_EPISODES, np.int64)]))
            xs.append(np.concatenate([np.full((len(left), N_IN), X_INIT), noisy]))
        super().__init__(genomes, *(np.concatenate(v) for v in (gi, ls, rs, xs)), spec)

    def fingerprints(self) -> list[Fingerprint]:
        p, res = self.positions, self.outcomes
        out = []
        for g in range(len(self.genomes)):
            j = res["judgment"][g * self.per:(g + 1) * self.per]
            st = res["steps"][g * self.per:(g + 1) * self.per]
            noisy = j[-NOISE_EPISODES:]
            out.append(Fingerprint(int(j[0]), int(res["crashes"][g * self.per]),
                                   j[1:1 + 2 * p].reshape(2, p).astype(np.int64),
                                   st[1:1 + 2 * p].reshape(2, p).astype(np.int64),
                                   j[1 + 2 * p:1 + 2 * p + p * p].reshape(p, p).astype(np.int64),
                                   np.bincount(noisy, minlength=3)[:3] / len(noisy)))
        return out


class BasinBatch(_EpisodesBatch):
    """One batch: the basins of judgment of `genomes` at every pair of `basin_pairs`."""

    def __init__(self, genomes: np.ndarray, spec):
        self.pairs = basin_pairs(spec.maze.load().positions)
        bx = basin_inputs()
        size, k = len(bx), len(self.pairs)
        n = len(genomes)
        gi = np.repeat(np.arange(n), k * size)
        left = np.tile(np.repeat([a for a, _ in self.pairs], size), n)
        right = np.tile(np.repeat([b for _, b in self.pairs], size), n)
        super().__init__(genomes, gi, left, right, np.tile(bx, (n * k, 1)), spec)

    def basins(self) -> np.ndarray:
        """(genomes, pairs, grid, grid) judgments (rows e2, columns e1)."""
        shape = (len(self.genomes), len(self.pairs), BASIN_GRID, BASIN_GRID)
        return self.outcomes["judgment"].reshape(shape).astype(np.int8)


def regions(grid: np.ndarray) -> int:
    """Connected regions of equal judgment (4-neighbour) in a basin."""
    g = np.asarray(grid)
    seen = np.zeros(g.shape, bool)
    count = 0
    h, w = g.shape
    for r0 in range(h):
        for c0 in range(w):
            if seen[r0, c0]:
                continue
            count += 1
            v = g[r0, c0]
            stack = [(r0, c0)]
            seen[r0, c0] = True
            while stack:
                r, c = stack.pop()
                for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                    if 0 <= rr < h and 0 <= cc < w and not seen[rr, cc] and g[rr, cc] == v:
                        seen[rr, cc] = True
                        stack.append((rr, cc))
    return count


def load_fingerprints(path: Path) -> dict | None:
    """A run's saved fingerprints, or None if there are none (a torn file, an older format)."""
    p = Path(path) / FINGERPRINTS
    if not p.exists():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k].copy() for k in z.files}
        if int(d.get("format", 1)) != FORMAT:
            return None
        fps = {int(g): Fingerprint(int(d["default"][k]), int(d["default_crashes"][k]), d["single"][k],
                                   d["single_steps"][k], d["task3"][k], d["noisy"][k])
               for k, g in enumerate(d["generations"])}
        pairs = [tuple(int(v) for v in ab) for ab in d["basin_pairs"]]
        basins = {int(g): {ab: d["basins"][k, j] for j, ab in enumerate(pairs)} for k, g in enumerate(d["basin_gens"])}
        dynamics = {int(g): {"motor": d["dyn_motor"][k], "after": d["dyn_after"][k], "whole": d["dyn_whole"][k],
                             "first": d["dyn_first"][k] if "dyn_first" in d else None}  # older files lack it
                    for k, g in enumerate(d["dyn_gens"])}
        return {"spec_hash": str(d["spec_hash"]), "fingerprints": fps, "agent1": int(d["agent1"]),
                "agent1_alt": int(d["agent1_alt"]), "agent2": int(d["agent2"]), "basins": basins,
                "dynamics": dynamics}
    except Exception:
        return None
