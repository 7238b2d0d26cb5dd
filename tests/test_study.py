"""`coordinator study`: a grid of runs on one pool whose runs equal standalone runs, which
resumes after a kill to the same tables, and whose claims and classes follow their rules."""
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.study.claims import decide, verdict, wilson
from coordinator.study.fingerprint import Fingerprint, regions
from helpers import ROOT, Procs, assert_same_run, images_loaded_in_chromium

TINY = """
name = "tiny"
seeds = [1, 2]
fingerprint_every = 3
[settings]
generations = 8
population = 40
t_max = 200
[agents]
agent1 = "generation:2"
agent2 = "last"
[[cell]]
name = "default"
[[cell]]
name = "elites-1"
elites = 1
seeds = [3]
"""
TABLES = ("metrics.csv", "run_claims.csv", "claims.csv")
RUNS = ("default-1", "default-2", "elites-1-3")


def study(procs, toml: Path, out: Path, *extra):
    return procs.start(["-m", "coordinator", "study", str(toml), "--out", str(out), "--quiet", *extra], "study")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny study, undisturbed."""
    tmp = tmp_path_factory.mktemp("study")
    (tmp / "tiny.toml").write_text(TINY)
    ps = Procs(tmp)
    try:
        s = study(ps, tmp / "tiny.toml", tmp / "out", "--workers", "2")
        assert s.wait(300) == 0, s.stderr()
    finally:
        ps.close()
    return tmp / "out"


def test_study_writes_its_runs_tables_and_page(reference, tmp_path):
    for r in RUNS:
        assert (reference / "runs" / r / "fingerprints.npz").exists()
    claims = (reference / "claims.csv").read_text().splitlines()
    assert claims[0] == "cell,claim,holds,runs,fraction,wilson_lo,wilson_hi,verdict"
    assert len(claims) == 1 + 2 * 11  # two cells, eleven claims
    rows = [r.split(",") for r in (reference / "metrics.csv").read_text().splitlines()[1:]]
    # generations 2 (Agent 1), 3, 6, 8 (every third and the last = Agent 2) of every run
    assert sorted({int(r[2]) for r in rows if r[0] == "default" and r[1] == "1"}) == [2, 3, 6, 8]
    assert {r[3] for r in rows if r[2] == "8"} == {"agent2"}
    assert images_loaded_in_chromium(reference / "study.html", tmp_path) == (3, 3)


def test_study_runs_equal_standalone_runs(reference, tmp_path):
    ps = Procs(tmp_path)
    try:
        c = ps.start(["-m", "coordinator", "run", "--out", str(tmp_path), "--name", "elites-1", "--elites", "1",
                      "--seed", "3", "--generations", "8", "--population", "40", "--t-max", "200", "--quiet",
                      "--workers", "1"], "run")
        assert c.wait(300) == 0, c.stderr()
    finally:
        ps.close()
    assert_same_run(tmp_path / "elites-1-3", reference / "runs" / "elites-1-3")


def test_killed_study_resumes_to_the_same_tables(reference, tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "out"
    ps = Procs(tmp_path)
    try:
        s = study(ps, tmp_path / "tiny.toml", out, "--workers", "2", "--concurrency", "2")
        hist = out / "runs" / "default-1" / "history.csv"
        end = time.time() + 120
        while time.time() < end and (not hist.exists() or len(hist.read_text().splitlines()) < 4):
            time.sleep(0.05)
        s.kill()  # SIGKILL, in the middle of the study
        s.wait(30)
        assert not (out / "claims.csv").exists(), "the study finished before it was killed: nothing was tested"
        again = study(ps, tmp_path / "tiny.toml", out, "--workers", "2", "--json")
        assert again.wait(300) == 0, again.stderr()
        summary = json.loads(again.all_lines[-1])
        assert summary["runs"] == 3 and 1 <= summary["computed"] <= 3
        done = study(ps, tmp_path / "tiny.toml", out, "--workers", "2", "--json")  # nothing left to compute
        assert done.wait(300) == 0 and json.loads(done.all_lines[-1])["computed"] == 0
    finally:
        ps.close()
    for name in TABLES:
        assert (out / name).read_text() == (reference / name).read_text(), name
    for r in RUNS:
        assert_same_run(out / "runs" / r, reference / "runs" / r)


@pytest.mark.parametrize("text, message", [
    ("name = 'x'\nseeds = [1]\ncolour = 'blue'\n", "unknown keys colour"),
    ("name = 'x'\nseeds = [1]\n[settings]\npopulation = 'many'\n", "population must be an integer"),
    ("name = 'x'\nseeds = [1]\n[settings]\nt_max = 1000000000\n", "t_max"),
    ("name = 'x'\nseeds = [1]\n[[cell]]\nname = 'a'\n[[cell]]\nname = 'a'\n", "duplicate cell name"),
    ("name = 'x'\nseeds = '5-2'\n", "seeds"),
    ("name = 'x'\nseeds = [1]\n[agents]\nagent1 = 'best'\n", "agent1"),
    ("name = 'x'\nseeds = [1]\n[[cell]]\nname = 'a'\ncolour = 1\n", "unknown settings of cell 'a': colour"),
])
def test_bad_study_files_are_one_line_errors_before_anything_runs(tmp_path, text, message):
    f = tmp_path / "s.toml"
    f.write_text(text)
    out = subprocess.run([sys.executable, "-m", "coordinator", "study", str(f), "--out", str(tmp_path / "o"),
                          "--workers", "0"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and message in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert not (tmp_path / "o").exists()


def test_wilson_intervals_match_hand_computed_values():
    # p = 1/2, n = 2: centre (0.5 + z^2/4) / (1 + z^2/2) = 0.5; half-width z sqrt(1/8 + z^2/16) / (1 + z^2/2)
    lo, hi = wilson(1, 2)
    assert abs(lo - 0.094531) < 1e-6 and abs(hi - 0.905469) < 1e-6
    lo, hi = wilson(10, 10)  # all: [n / (n + z^2), 1]
    assert abs(lo - 10 / (10 + 1.959963984540054 ** 2)) < 1e-12 and abs(hi - 1.0) < 1e-12
    lo, hi = wilson(0, 5)
    assert lo == 0.0 and abs(hi - 1.959963984540054 ** 2 / (5 + 1.959963984540054 ** 2)) < 1e-12
    lo, hi = wilson(7, 10)  # the roots of (0.7 - p)^2 = z^2 p (1 - p) / 10
    assert abs(lo - 0.3967781) < 1e-6 and abs(hi - 0.8922087) < 1e-6
    assert verdict(10, 10) == "reproduced" and verdict(0, 10) == "not reproduced" and verdict(1, 2) == "undecided"


def _fp(single, task3, default=2, noisy=(0, 0, 1), crashes=0, steps=None):
    p = single.shape[1]
    return Fingerprint(default, crashes, single, np.zeros((2, p), int) if steps is None else steps, task3,
                       np.array(noisy, float))


def test_strategy_classes_follow_their_thresholds():
    p = 30
    pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
    correct = np.array([np.full(p, 1), np.full(p, 2)])
    first = np.where(pl > pr, 1, 2)
    assert _fp(np.ones((2, p), int), first).strategy() == "always-left"
    assert _fp(np.zeros((2, p), int), first).strategy() == "no-judgment"
    partial = correct.copy()
    partial[1, :5] = 1  # 55 of 60 correct: below 0.95
    assert _fp(partial, first).strategy() == "partial"
    assert _fp(correct, first).strategy() == "follows-first-token"
    assert _fp(correct, np.ones((p, p), int)).strategy() == "any-L-left"
    assert _fp(correct, np.full((p, p), 2)).strategy() == "other"
    fp = _fp(correct, first)
    assert fp.first_token_fraction() == 1.0 and fp.single_accuracy() == 1.0


def test_claims_of_one_run():
    p = 30
    pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
    correct = np.array([np.full(p, 1), np.full(p, 2)])
    by_distance = np.where(np.abs(pr - pl) >= 27, 2, 1)
    half = correct.copy()
    half[0, :12] = 2  # 48 of 60: accuracy 0.8
    steps = np.array([100 - np.arange(1, p + 1), np.full(p, 70)])  # steps + Position constant in task 1
    agent1 = _fp(half, by_distance, noisy=(0, 0.3, 0.7), crashes=2)
    agent2 = _fp(correct, np.where(pl > pr, 1, 2), steps=steps)
    maze = np.zeros((41, 41), int)
    maze[:, 20:] = 1
    maze[:10, :5] = 2
    held = decide(4500, 4500, agent1, agent2, {(25, 30): maze})
    assert held == {f"C{k}": True for k in range(1, 12)}
    held = decide(4400, 4500, agent2, agent1, {(25, 30): np.zeros((41, 41), int)})
    assert not any(held[c] for c in ("C1", "C2", "C3", "C7", "C8", "C11"))
    assert regions(maze) == 3 and regions(np.zeros((3, 3))) == 1
