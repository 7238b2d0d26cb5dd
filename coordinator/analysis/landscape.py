"""`coordinator landscape`: the scores of random genomes before any evolution, under a run's
settings and the score's readings (docs/REPLICATION.md, "The landscape before evolution").

N genomes are drawn as a run of population N draws its first generation (the run spec's seed and
initial ranges: `GA.init`) and scored through the pool on that generation's arrangements, so the
landscape of N = the population is exactly a run's generation 1.  It reports the totals'
quantiles, the fraction at or above given totals, the best, and the one-sided agents: genomes
whose 60 noiseless single-token judgments are all the same arm (the strategy classes
always-left and always-right of coordinator/study/fingerprint.py), found in two passes (the
genomes whose task-1 and task-2 trials all end at one arm, then those among them that do so at
every Position).  Beside them, the best score the paper's Agent 1 can have (Fig. 6).
"""
from __future__ import annotations

import argparse
import json
import time
import uuid
from dataclasses import dataclass, replace
from itertools import product

import numpy as np

from common.model.constants import CRASH_COUNTS, GATES, LEFT, RIGHT
from common.model.params import MAX_POINTS, MAX_T_MAX, MAX_TRIALS, ModelParams
from common.settings import add_flags, check, setting
from common.wire.tmaze import EpisodesPayload, EpisodeWork, GAWork
from common.wire.zconfig import add_zenoh_args

from ..argcheck import settings_from_args, spec_from_flags, validate_transport
from ..errors import CLIError
from ..ga.ga import GA
from ..inprocess import pool_client
from ..pool.server import PoolError
from ..pool.session import Transport, open_pool
from ..pool.settings import PoolSettings
from ..progress import Progress, fmt_duration
from ..spec import MAX_POPULATION, RunSpec, add_spec_flags

QUANTILES = (0.01, 0.1, 0.5, 0.9, 0.99, 0.999)
AT_LEAST = (3500, 2900)  # the one-sided plateau of today's score; about the paper's Agent 1 (issue 25)
MAX_TOTAL = 3 * MAX_TRIALS * 2 * MAX_POINTS * MAX_T_MAX  # beyond any score
CHUNK = 2000  # genomes per episodes batch of the one-sided passes (an item carries its batch's genomes)

# Fig. 6 (a), noise 0, as the paper's text gives it: Positions 0..30 of each task and the judgment
# there ("correct", "opposite", "none"). 31 ticks, though 30 Positions exist (docs/MODEL.md section 9).
PAPER_AGENT1 = {
    1: {"correct": [0, *range(15, 25)], "opposite": [*range(1, 7), 8, 9, *range(25, 31)], "none": [7, *range(10, 15)]},
    2: {"correct": [19, 20, 21, *range(23, 30)], "opposite": [*range(0, 19), 22, 30], "none": []},
}
PAPER_AGENT1_WALL_FROM = 70  # a "none" trial pushing a wall from here to t_max (a climb of 60 and the turn)


@dataclass(frozen=True)
class LandscapeSettings:
    """`coordinator landscape`."""

    genomes: int = setting(100_000, "random genomes to score", lo=1, hi=MAX_POPULATION)
    all_readings: bool = setting(False, "score under every reading of the gate and the crash count "
                                 "(the one-sided passes run once)")

    def __post_init__(self):
        check(self)


def readings_of(spec: RunSpec, every: bool) -> list[ModelParams]:
    """The model parameters to score under: the spec's, or the spec's under each reading."""
    if not every:
        return [spec.model]
    return [replace(spec.model, gate=g, crashes=c) for g, c in product(GATES, CRASH_COUNTS)]


def paper_agent1(params: ModelParams, trials: int) -> dict:
    """The expected best total of the paper's Agent 1 on `trials` trials per task drawn uniformly
    over Fig. 6's 31 Positions: every token perceived, task 3 run (it reaches each arm at some
    Positions) and always ending at an arm; `no_crash` with no crash at all, `wall` with each
    "none" trial of task 1 pushing one wall from step PAPER_AGENT1_WALL_FROM to the end."""
    p, g, c = params.perceive_points, params.goal_points, params.crash_points
    frac = {t: len(v["correct"]) / 31 for t, v in PAPER_AGENT1.items()}
    none = sum(len(v["none"]) for v in PAPER_AGENT1.values()) / 31
    best = trials * (p + g * frac[1]) + trials * (p + g * frac[2]) + trials * (p + g)
    refused = params.t_max - PAPER_AGENT1_WALL_FROM
    crashes = refused if params.crashes == "per-step" else 1
    return {"no_crash": round(best, 1), "wall": round(best + trials * none * c * crashes, 1),
            "correct_task1": len(PAPER_AGENT1[1]["correct"]), "correct_task2": len(PAPER_AGENT1[2]["correct"])}


class Landscape:
    """The landscape of `n` genomes of `spec`'s first generation, on a pool client."""

    def __init__(self, spec: RunSpec, n: int, client, progress: Progress, shown: dict | None = None):
        self.spec, self.n, self.client, self.progress = spec, n, client, progress
        self.shown = {} if shown is None else shown  # the pass in progress, for `coordinator status`
        self.ga_settings = replace(spec.ga, population=n, elites=min(spec.ga.elites, n))
        self.maze = spec.maze.load()
        self.ga = GA(self.ga_settings, self.maze.positions)
        self.first = self.ga.init()
        self.genomes = self.first.given
        self.agent_steps = 0

    def scores(self, params: ModelParams) -> np.ndarray:
        """(n, 4) task scores and totals under `params`, as the run's generation 1 gets them."""
        s = self.ga_settings
        arr = self.ga.ask(self.first).arrangements
        work = GAWork(self.n, s.seed, 1, s.trials, arr, params, self.spec.maze.text, genomes=self.genomes)
        label = f"scoring ({params.gate}, {params.crashes})"
        sub = self.client.run(work, "landscape-ga", progress=lambda d, t: self._show(label, d, t, "genomes"))
        self.agent_steps += sub.agent_steps
        return sub.results["scores"]

    def one_sided(self) -> np.ndarray:
        """Each genome's side if all its 60 noiseless single-token judgments are that arm (LEFT,
        RIGHT), else 0.  Its trials' judgments do not depend on the score's readings."""
        s = self.ga_settings
        k = s.trials
        rows = np.arange(self.n)
        arr = self.ga.arrangements_of(1, 0, self.n)
        t1, t2 = (np.broadcast_to(arr[t], (self.n, k)) for t in ("task1", "task2"))
        left = np.concatenate([t1, np.zeros((self.n, k), np.int64)], axis=1)
        right = np.concatenate([np.zeros((self.n, k), np.int64), t2], axis=1)
        first = self._same_side(rows, left, right, "one-sided, the scored trials")
        cand = rows[first != 0]
        p = np.arange(1, self.maze.positions + 1)
        z = np.zeros_like(p)
        every_l = np.tile(np.concatenate([p, z]), (len(cand), 1))
        every_r = np.tile(np.concatenate([z, p]), (len(cand), 1))
        out = np.zeros(self.n, np.int64)
        out[cand] = self._same_side(cand, every_l, every_r, "one-sided, every Position")
        return out

    def _same_side(self, rows, left, right, label) -> np.ndarray:
        """For genomes `rows`, episodes at (left[i], right[i]) (noiseless): the arm every one of
        a genome's episodes ended at, or 0."""
        per = left.shape[1]
        subs = []
        for a in range(0, len(rows), CHUNK):
            sel = rows[a:a + CHUNK]
            m = len(sel)
            gi = np.repeat(np.arange(m), per)
            payload = EpisodesPayload(self.genomes[sel], gi, left[a:a + m].ravel(), right[a:a + m].ravel(),
                                      np.full((m * per, 12), 0.5), self.spec.model, self.spec.maze.text)
            subs.append((a, m, self.client.submit(EpisodeWork(payload), "landscape-episodes")))
        out = np.zeros(len(rows), np.int64)
        for k, (a, m, sub) in enumerate(subs):
            self.client.wait(sub)
            self._show(label, k + 1, len(subs), "batches")
            self.agent_steps += sub.agent_steps
            j = sub.results["judgment"].reshape(m, per)
            same = (j == j[:, :1]).all(axis=1) & np.isin(j[:, 0], (LEFT, RIGHT))
            out[a:a + m] = np.where(same, j[:, 0], 0)
        return out

    def _show(self, label, done, total, unit):
        self.shown.update(done=done, total=total, unit=unit.rstrip("s"))
        if self.progress.due(done >= total):
            self.progress.show([f"landscape {label}: {done:,}/{total:,} {unit}"], final=done >= total)


def summary(totals: np.ndarray, sides: np.ndarray, at_least=AT_LEAST) -> dict:
    """The numbers of one reading's landscape."""
    n = len(totals)
    out = {"mean": round(float(totals.mean()), 1), "best": int(totals.max()),
           "quantiles": {f"{q:g}": float(np.quantile(totals, q)) for q in QUANTILES}}
    for a in at_least:
        out[f"count_at_least_{a}"] = int((totals >= a).sum())
        out[f"fraction_at_least_{a}"] = float((totals >= a).sum() / n)
    one = sides != 0
    out["one_sided_best"] = int(totals[one].max()) if one.any() else None
    out["best_not_one_sided"] = int(totals[~one].max()) if (~one).any() else None
    return out


@dataclass(frozen=True)
class LandscapeCommand:
    """`coordinator landscape`'s arguments, checked."""

    settings: LandscapeSettings
    spec: RunSpec  # the GA's initial-population settings, the model and the maze
    transport: Transport
    at: tuple[int, ...] = AT_LEAST  # totals to count genomes at or above
    json: bool = False
    in_process: bool = False
    quiet: bool = False


def cmd_landscape(c: LandscapeCommand) -> int:
    spec, n = c.spec, c.settings.genomes
    progress = Progress(c.quiet, tty_s=0.2, plain_s=30.0)
    t0 = time.monotonic()
    try:
        if c.in_process:
            result = _landscape(c, pool_client(None), progress, {})
        else:
            shown = {"kind": "sweep", "name": f"landscape of {n:,} genomes", "seed": spec.ga.seed, "done": 0,
                     "total": 0, "unit": "genome", "eta_s": None}  # what the progress line shows, for status
            with open_pool(c.transport, f"landscape-{uuid.uuid4().hex[:8]}", describe=lambda: shown) as server:
                result = _landscape(c, pool_client(server), progress, shown)
    except (ValueError, PoolError) as exc:
        raise CLIError(str(exc)) from None
    finally:
        progress.close()
    result["seconds"] = round(time.monotonic() - t0, 1)
    if c.json:
        print(json.dumps(result, indent=2))
    else:
        print(_text(result))
    return 0


def _landscape(c: LandscapeCommand, client, progress, shown: dict) -> dict:
    spec, n = c.spec, c.settings.genomes
    land = Landscape(spec, n, client, progress, shown)
    sides = land.one_sided()
    readings = []
    for params in readings_of(spec, c.settings.all_readings):
        totals = land.scores(params)[:, 3]
        readings.append({"gate": params.gate, "crashes": params.crashes, **summary(totals, sides, c.at),
                         "paper_agent1": paper_agent1(params, spec.ga.trials)})
    s = spec.ga
    return {"maze": spec.maze.name, "genomes": n, "seed": s.seed, "init_weight": s.init_weight, "init_eta": s.init_eta,
            "trials": s.trials, "arrangements": s.arrangements, "max_total": spec.model.max_total(s.trials),
            "one_sided": {"count": int((sides != 0).sum()), "fraction": float((sides != 0).mean()),
                          "always_left": int((sides == LEFT).sum()), "always_right": int((sides == RIGHT).sum())},
            "readings": readings, "agent_steps": int(land.agent_steps)}


def _text(r: dict) -> str:
    one = r["one_sided"]
    head = (f"landscape of {r['genomes']:,} random genomes in {r['maze']} (seed {r['seed']}, initial weights "
            f"U(-{r['init_weight']:g}, {r['init_weight']:g}), learning rates U(-{r['init_eta']:g}, {r['init_eta']:g}); "
            f"{r['trials']} trials per task, {r['arrangements']} arrangements of generation 1; "
            f"the maximum is {r['max_total']})")
    ats = [k.removeprefix("fraction_at_least_") for k in r["readings"][0] if k.startswith("fraction_at_least_")]
    cols = ["gate", "crashes", "median", "q0.99", "q0.999", "best", *[f">= {a}" for a in ats],
            "best one-sided", "best other", "paper's Agent 1 at most"]
    rows = []
    for x in r["readings"]:
        q = x["quantiles"]
        a1 = x["paper_agent1"]
        rows.append([x["gate"], x["crashes"], f"{q['0.5']:g}", f"{q['0.99']:g}", f"{q['0.999']:g}", str(x["best"]),
                     *[f"{100 * x['fraction_at_least_' + a]:.3f} %" for a in ats],
                     str(x["one_sided_best"]), str(x["best_not_one_sided"]), f"{a1['no_crash']:g} ({a1['wall']:g})"])
    widths = [max(len(c), *(len(row[i]) for row in rows)) for i, c in enumerate(cols)]
    table = [" | ".join(c.ljust(w) for c, w in zip(cols, widths))] + \
            [" | ".join(v.ljust(w) for v, w in zip(row, widths)) for row in rows]
    foot = (f"one-sided agents (all 60 single-token judgments at one arm): {one['count']:,} "
            f"({100 * one['fraction']:.2f} %: {one['always_left']:,} always left, {one['always_right']:,} always right)\n"
            f"paper's Agent 1 at most: Fig. 6's judgments, every token perceived, no crash (in brackets: each "
            f"'none' trial pushing a wall from step {PAPER_AGENT1_WALL_FROM})\n"
            f"{r['agent_steps']:,} agent-steps in {fmt_duration(r['seconds'])}")
    return "\n".join([head, *table, foot])


def _at(v: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in v.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--at needs comma-separated whole totals, got {v!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("--at needs at least one total")
    if any(abs(x) > MAX_TOTAL for x in vals):
        raise argparse.ArgumentTypeError(f"--at totals lie within -{MAX_TOTAL}..{MAX_TOTAL}")
    return vals


def validate_landscape(args) -> LandscapeCommand:
    settings = settings_from_args(LandscapeSettings, args)
    spec = spec_from_flags(args)
    workers = args.workers if args.workers is not None else (0 if args.connect else -1)
    tr = validate_transport(args, settings_from_args(PoolSettings, args, workers=workers))
    return LandscapeCommand(settings, spec, tr, args.at, args.json, args.in_process, args.quiet)


def add_commands(sub) -> None:
    p = sub.add_parser("landscape", help="random genomes' scores before any evolution, under the score's readings")
    add_flags(p, LandscapeSettings)
    p.add_argument("--at", type=_at, default=AT_LEAST, help="totals to count genomes at or above (default: 3500,2900)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core, or none with --connect)")
    p.add_argument("--in-process", action="store_true", help="compute here, without Zenoh")
    p.add_argument("--quiet", action="store_true")
    add_spec_flags(p)
    add_zenoh_args(p)
    p.set_defaults(value_of=validate_landscape, main=cmd_landscape)
