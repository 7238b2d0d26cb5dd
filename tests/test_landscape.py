"""`coordinator landscape`: random genomes scored before any evolution (issue 25, part 2)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from common.model.constants import LEFT, RIGHT
from common.model.evaluate import evaluate_episodes
from coordinator.analysis.landscape import Landscape, paper_agent1, summary
from coordinator.ga.rundir import RunDir
from coordinator.inprocess import pool_client
from coordinator.progress import Progress
from coordinator.spec import RunSpec
from helpers import ROOT

KEPT = ROOT / "docs/study/reconstruction-full/runs/s3c60-bar-1"


def test_a_landscape_of_the_population_is_the_runs_first_generation():
    """Same genomes, same arrangements, same scores: the kept run's generation 1 row."""
    spec = RunDir.open(KEPT).spec
    land = Landscape(spec, spec.ga.population, pool_client(None), Progress(quiet=True))
    scores = land.scores(spec.model)
    row = (KEPT / "history.csv").read_text().splitlines()[1].split(",")
    assert row[0] == "1"
    best = scores[np.argmax(scores[:, 3])]
    assert int(best[3]) == int(row[4])
    assert f"{scores[:, 3].mean():.4f}" == row[5] and float(np.median(scores[:, 3])) == float(row[6])
    assert land.agent_steps == int(row[7])


@pytest.fixture(scope="module")
def small():
    spec = RunSpec().with_flat({"seed": 3})
    land = Landscape(spec, 600, pool_client(None), Progress(quiet=True))
    return spec, land, land.one_sided()


def test_one_sided_agents_are_those_with_one_arm_at_every_position(small):
    """The two passes find exactly the genomes whose 60 noiseless single-token judgments are one
    arm (checked here on every genome, in one batch)."""
    spec, land, sides = small
    p = land.maze.positions
    n = land.n
    pos = np.arange(1, p + 1)
    gi = np.repeat(np.arange(n), 2 * p)
    left = np.tile(np.concatenate([pos, np.zeros(p, int)]), n)
    right = np.tile(np.concatenate([np.zeros(p, int), pos]), n)
    j = evaluate_episodes(land.genomes, gi, left, right, maze=land.maze, params=spec.model).judgment.reshape(n, 2 * p)
    want = np.where((j == j[:, :1]).all(axis=1) & np.isin(j[:, 0], (LEFT, RIGHT)), j[:, 0], 0)
    assert np.array_equal(sides, want)
    assert (sides == LEFT).any() and (sides == RIGHT).any() and (sides == 0).any()


def test_the_summary_counts_what_it_says(small):
    spec, land, sides = small
    totals = land.scores(spec.model)[:, 3]
    s = summary(totals, sides, (3500, 2900))
    assert s["count_at_least_3500"] == int((totals >= 3500).sum()) > 0
    assert s["fraction_at_least_2900"] == (totals >= 2900).mean()
    assert s["best"] == totals.max() and s["one_sided_best"] == totals[sides != 0].max()
    assert s["quantiles"]["0.5"] == np.median(totals)


def test_the_paper_agent1_bound_follows_fig6():
    """Fig. 6: task 1 correct at 11 of 31 ticks, task 2 at 10; every token perceived, task 3 at
    an arm: 10 (50 + 100 x 11/31) + 10 (50 + 100 x 10/31) + 10 x 150 = 3177.4 (issue 25: "about
    3,170"); a 'none' trial (6 of 31 in task 1) pushing a wall for 430 steps costs 2150 per step
    counted, 5 per contact."""
    spec = RunSpec()
    a = paper_agent1(spec.model, 10)
    assert a["no_crash"] == pytest.approx(3177.4, abs=0.05)
    assert a["wall"] == pytest.approx(3177.4 - 10 * 6 / 31 * 5 * 430, abs=0.1)
    contact = paper_agent1(RunSpec().with_flat({"crashes": "per-contact"}).model, 10)
    assert contact["wall"] == pytest.approx(3177.4 - 10 * 6 / 31 * 5, abs=0.1)


def test_the_command_prints_every_reading_as_json():
    out = subprocess.run([sys.executable, "-m", "coordinator", "landscape", "--genomes", "150", "--in-process",
                          "--all-readings", "--json", "--quiet", "--maze", "stem3-climb60-side", "--init-weight", "1.0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["maze"] == "stem3-climb60-side" and r["genomes"] == 150 and r["init_weight"] == 1.0
    assert [(x["gate"], x["crashes"]) for x in r["readings"]] == [
        (g, c) for g in ("each-positive", "sum-positive", "each-arrival") for c in ("per-step", "per-contact")]
    for x in r["readings"]:
        assert {"fraction_at_least_3500", "fraction_at_least_2900", "best", "quantiles", "one_sided_best"} <= set(x)
    assert r["one_sided"]["count"] == r["one_sided"]["always_left"] + r["one_sided"]["always_right"]


@pytest.mark.parametrize("argv", [["--genomes", "0"], ["--at", "x"], ["--gate", "both"]])
def test_bad_input_is_one_line_and_exit_2(argv):
    out = subprocess.run([sys.executable, "-m", "coordinator", "landscape", "--in-process", *argv],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 2 and "error" in out.stderr.splitlines()[-1]


def test_a_runs_best_agent_class_is_its_single_token_judgments(small):
    """The class a run's progress line names (coordinator/behaviour.py) agrees with the
    landscape's one-sided passes on every genome of one side, and is never one-sided otherwise."""
    from coordinator.ga.run import BestClass

    spec, land, sides = small
    best = BestClass(spec, pool_client(None))
    for side, want in ((LEFT, "always-left"), (RIGHT, "always-right")):
        for g in np.flatnonzero(sides == side)[:3]:
            assert best.of(land.genomes[g]) == want
    others = {best.of(land.genomes[g]) for g in np.flatnonzero(sides == 0)[:20]}
    assert others and others <= {"no-judgment", "partial", "discriminates"}
