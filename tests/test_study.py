"""`coordinator study`: a grid of runs on one pool whose runs equal standalone runs, which
resumes after a kill to the same tables, and whose claims and classes follow their rules."""
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.study.claims import AGENT1_CLAIMS, IDS, claims_of, decide, verdict, wilson
from coordinator.study.dynamics import _first_sight, agent_dynamics, motor_class, same_share
from coordinator.study.fingerprint import BASIN_PAPER, Fingerprint, basin_pairs, regions
from common.model.maze import DEFAULT_MAZE
from coordinator.study.report import choose_cell
from coordinator.study.spec import FIRST_PARTIAL, PAPER_AGENT1, AgentRule, second_agent1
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
TABLES = ("metrics.csv", "run_claims.csv", "claims.csv", "screening.csv")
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
    assert claims[0] == "cell,claim,agent1_rule,holds,runs,fraction,wilson_lo,wilson_hi,verdict"
    # two cells; thirteen claims, the seven Agent-1 claims again under first-partial
    assert len(claims) == 1 + 2 * (13 + 7)
    assert sum(",first-partial," in c for c in claims) == 2 * 7
    rows = [r.split(",") for r in (reference / "metrics.csv").read_text().splitlines()[1:]]
    # generations 2 (Agent 1), 3, 6, 8 (every third and the last = Agent 2) of every run
    assert sorted({int(r[2]) for r in rows if r[0] == "default" and r[1] == "1"}) == [2, 3, 6, 8]
    assert {r[3] for r in rows if r[2] == "8"} <= {"agent2", "agent1_alt+agent2"}
    screening = (reference / "screening.csv").read_text().splitlines()
    # a new run's maze meets every check, so both cells may be chosen (docs/REPLICATION.md's rule)
    assert len(screening) == 3 and screening[1].startswith(f"default,{DEFAULT_MAZE},1,2,")
    assert (reference / "choice.txt").read_text().strip() in ("default", "elites-1")
    assert images_loaded_in_chromium(reference / "study.html", tmp_path) == (5, 5)
    page = (reference / "study.html").read_text()
    # the pace of evolution, per run (issue 38): the first generation at 95 % of the maximum, as
    # its history says, and the best total at generation 100 (of the last, in these 8-generation runs)
    pace = [r.split(",") for r in (reference / "pace.csv").read_text().splitlines()]
    assert pace[0] == ["cell", "seed", "first_95", "best_gen100"] and len(pace) == 1 + len(RUNS)
    for cell, seed, first, g100 in pace[1:]:
        h = [list(map(float, r.split(",")[:5])) for r in
             (reference / "runs" / f"{cell}-{seed}" / "history.csv").read_text().splitlines()[1:]]
        near = [int(g) for g, *_, total in h if total >= 0.95 * 4500]
        assert first == (str(near[0]) if near else "never") and int(g100) == int(h[-1][4])
    assert "first generation at 95 % of the maximum, by seed" in page
    # the page opens with what a researcher reads first: the claims x cells matrix, then the forest
    assert page.index('alt="Claims x cells') < page.index('alt="Claims across seeds') < page.index("Key numbers")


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


def test_kept_runs_restored_on_a_fresh_checkout_resume_the_study_without_computing(reference, tmp_path):
    """benchmarks/keep_study.py: a finished study's runs kept (about 100 kB each, no checkpoint)
    and restored into an empty study directory are finished runs to `coordinator study`: it
    computes nothing and writes the same tables."""
    kept, out = tmp_path / "kept", tmp_path / "fresh"
    keep = [sys.executable, str(ROOT / "benchmarks" / "keep_study.py")]
    r = subprocess.run(keep + [str(reference), "--kept", str(kept)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and f"kept {len(RUNS)} finished runs" in r.stdout, r.stdout + r.stderr
    assert sorted(p.name for p in kept.iterdir()) == sorted(RUNS)
    assert not any(kept.rglob("checkpoint.npz")) and sum(f.stat().st_size for f in kept.rglob("*")) < 200_000 * len(RUNS)
    r = subprocess.run(keep + [str(out), "--kept", str(kept), "--restore"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and f"restored {len(RUNS)} finished runs" in r.stdout, r.stdout + r.stderr
    (tmp_path / "tiny.toml").write_text(TINY)
    ps = Procs(tmp_path)
    try:
        again = study(ps, tmp_path / "tiny.toml", out, "--workers", "0", "--json")
        assert again.wait(120) == 0, again.stderr()
        assert json.loads(again.all_lines[-1])["computed"] == 0
    finally:
        ps.close()
    for name in TABLES:
        assert (out / name).read_text() == (reference / name).read_text(), name


def test_one_cell_of_a_study_runs_alone_and_its_tables_cover_that_cell(reference, tmp_path):
    """--cell NAME: only that cell's runs are run (here: all finished already, so nothing is
    computed), and its tables are the whole study's rows of that cell; an unknown cell is a
    one-line error before anything is written."""
    import shutil

    (tmp_path / "tiny.toml").write_text(TINY)
    bad = subprocess.run([sys.executable, "-m", "coordinator", "study", str(tmp_path / "tiny.toml"), "--out",
                          str(tmp_path / "o"), "--workers", "0", "--cell", "nope"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "no such cell" in bad.stderr and "elites-1" in bad.stderr, bad.stderr
    assert not (tmp_path / "o").exists()
    out = tmp_path / "one"
    shutil.copytree(reference / "runs", out / "runs")
    ps = Procs(tmp_path)
    try:
        s = study(ps, tmp_path / "tiny.toml", out, "--workers", "0", "--cell", "elites-1", "--json")
        assert s.wait(120) == 0, s.stderr()
        summary = json.loads(s.all_lines[-1])
        assert summary["runs"] == 1 and summary["computed"] == 0, summary
    finally:
        ps.close()
    for name in ("metrics.csv", "run_claims.csv"):
        mine = (out / name).read_text().splitlines()
        whole = (reference / name).read_text().splitlines()
        assert mine == [whole[0]] + [row for row in whole[1:] if row.startswith("elites-1,")], name


@pytest.mark.parametrize("text, message", [
    ("name = 'x'\nseeds = [1]\ncolour = 'blue'\n", "unknown keys colour"),
    ("name = 'x'\nseeds = [1]\n[settings]\npopulation = 'many'\n", "population must be an integer"),
    ("name = 'x'\nseeds = [1]\n[settings]\nt_max = 1000000000\n", "t_max"),
    ("name = 'x'\nseeds = [1]\n[[cell]]\nname = 'a'\n[[cell]]\nname = 'a'\n", "duplicate cell name"),
    ("name = 'x'\nseeds = '5-2'\n", "seeds"),
    ("name = 'x'\nseeds = [1]\n[agents]\nagent1 = 'best'\n", "agent1"),
    ("name = 'x'\nseeds = [1]\n[[cell]]\nname = 'a'\ncolour = 1\n", "cell 'a': unknown key: colour"),
    ("name = 'x'\nseeds = [1]\n[[cell]]\nname = 'a'\n[[cell]]\nname = 'b'\ngate = 'sometimes'\n",
     "cell 'b': gate must be one of"),  # a bad value names its cell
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


def _dyn(motor, after=None, whole=None, p=30):
    return {"motor": motor, "after": np.arange(p) if after is None else after,
            "whole": np.arange(p) if whole is None else whole}


def _motor(f, steps=60, t_max=100):
    m = np.full((t_max, 3), np.nan)
    t = np.arange(steps)
    m[:steps] = np.stack([f(t, q) for q in range(3)], axis=1)
    return m


PERIODIC = _motor(lambda t, q: 0.5 + 0.2 * np.sin(2 * np.pi * t / 4 + q))
FIXED = _motor(lambda t, q: np.full(len(t), 0.3 + 0.1 * q))


def test_claims_of_one_run():
    p = 30
    pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
    correct = np.array([np.full(p, 1), np.full(p, 2)])
    by_distance = np.where(np.abs(pr - pl) >= 27, 2, 1)
    half = correct.copy()
    half[0, :12] = 2  # 48 of 60: accuracy 0.8, two judgments in task 1
    half[1, :3] = 0  # and in task 2: 45 of 60
    agent1 = _fp(half, by_distance, noisy=(0, 0.3, 0.7), crashes=2)
    agent2 = _fp(correct, np.where(pl > pr, 1, 2))
    maze = np.zeros((41, 41), int)
    maze[:, 20:] = 1
    maze[:10, :5] = 2
    same = np.zeros(p, int)
    same[:3] = [7, 8, 9]  # 27 of 30 Positions alike: 0.9
    best = {1: 3000, 2: 2000, 100: 2900, 300: 4300}
    fps = {2: agent1, 300: agent2}
    dyn = {2: _dyn(PERIODIC), 300: _dyn(FIXED, after=same)}
    held = decide(best, 4500, fps, {2: {(25, 30): maze}}, dyn, 2, 300)
    assert held == {c: True for c in IDS}
    # the whole trajectory alike is enough for C11; C1 needs gen-100's best exceeded and 95 % of the maximum
    assert decide(best, 4500, fps, {}, {2: _dyn(PERIODIC), 300: _dyn(FIXED, whole=same)}, 2, 300)["C11"]
    assert not decide({**best, 300: 4200}, 4500, fps, {}, dyn, 2, 300)["C1"]
    assert not decide({**best, 100: 4300}, 4500, fps, {}, dyn, 2, 300)["C1"]
    fps_swapped = {2: agent2, 300: agent1}
    held = decide({1: 3000, 2: 3700, 100: 2900, 300: 4300}, 4500, fps_swapped, {2: {(25, 30): np.zeros((41, 41))}},
                  {2: _dyn(FIXED), 300: _dyn(PERIODIC, after=np.arange(p))}, 2, 300)
    assert not any(held[c] for c in ("C2", "C3", "C7", "C8", "C11", "C12", "C13"))
    # one-sided (accuracy 0.5) is not Position-dependent, however low its accuracy
    assert not decide(best, 4500, {2: _fp(np.ones((2, p), int), by_distance), 300: agent2}, {}, dyn, 2, 300)["C3"]
    assert regions(maze) == 3 and regions(np.zeros((3, 3))) == 1
    assert set(AGENT1_CLAIMS) < set(IDS)


def test_the_readings_rules_revise_c1_and_c11_only():
    """C1 counts from generation 1 (a run solved by generation 100 can hold it); C11 looks at the
    FIRST_STEPS choices from first sight (a climbing agent's later steps differ with the
    Position); every other claim is judged as in the reconstruction rules."""
    p = 30
    pl, pr = np.meshgrid(np.arange(1, p + 1), np.arange(1, p + 1), indexing="ij")
    correct = np.array([np.full(p, 1), np.full(p, 2)])
    fps = {100: _fp(correct, np.where(pl > pr, 1, 2)), 300: _fp(correct, np.where(pl > pr, 1, 2))}
    same = np.zeros(p, int)
    dyn = {100: {**_dyn(FIXED), "first": np.arange(p)}, 300: {**_dyn(FIXED), "first": same}}
    solved_early = {1: 3500, 100: 4500, 300: 4500}
    old = decide(solved_early, 4500, fps, {}, dyn, 100, 300)
    new = decide(solved_early, 4500, fps, {}, dyn, 100, 300, "readings")
    assert not old["C1"] and new["C1"]
    assert not old["C11"] and new["C11"]  # "after" differs at every Position, the first six steps do not
    assert {c: v for c, v in old.items() if c not in ("C1", "C11")} == \
        {c: v for c, v in new.items() if c not in ("C1", "C11")}
    assert not decide({1: 4500, 100: 4500, 300: 4500}, 4500, fps, {}, dyn, 100, 300, "readings")["C1"]
    with pytest.raises(ValueError, match="first-sight"):
        decide(solved_early, 4500, fps, {}, {100: _dyn(FIXED), 300: {**_dyn(FIXED), "first": None}}, 100, 300,
               "readings")
    with pytest.raises(ValueError, match="rules"):
        decide(solved_early, 4500, fps, {}, dyn, 100, 300, "newest")
    assert [c.id for c in claims_of("readings")] == list(IDS)
    assert [c.rule for c in claims_of("readings")] != [c.rule for c in claims_of("reconstruction")]


def test_first_sight_choices_are_a_prefix_of_those_after_it():
    """agent_dynamics: `first` tells Positions apart exactly as the first FIRST_STEPS choices
    after first sight do (on an evolved agent of the kept full study)."""
    from common.model.genome import load_genome
    from coordinator.ga.rundir import RunDir
    from helpers import ROOT

    run = ROOT / "docs/study/reconstruction-full/runs/s3c60-bar-3"
    spec = RunDir.open(run).spec
    d = agent_dynamics(load_genome(run / "best/gen_01500.npz"), spec)
    assert d["first"].shape == d["after"].shape == (30,)
    assert same_share(d["first"]) >= same_share(d["after"])  # a prefix can only merge sequences
    for i in range(30):
        for j in range(30):
            assert d["after"][i] != d["after"][j] or d["first"][i] == d["first"][j]


def test_motor_outputs_are_classed_fixed_periodic_or_neither():
    assert motor_class(FIXED) == ("fixed", 0)
    assert motor_class(PERIODIC) == ("periodic", 4)
    assert motor_class(_motor(lambda t, q: 0.5 + 0.2 * np.sin(2 * np.pi * t / 3))) == ("periodic", 3)
    assert motor_class(_motor(lambda t, q: 0.1 + 0.01 * t)) == ("neither", 0)  # a drift
    assert motor_class(_motor(lambda t, q: 0.5 + 0.2 * np.sin(2 * np.pi * t / 4), steps=25)) == ("neither", 0)
    noise = np.random.default_rng(0)
    assert motor_class(_motor(lambda t, q: noise.random(len(t)))) == ("neither", 0)
    assert motor_class(_motor(lambda t, q: 0.4 + 0.001 * np.sin(t))) == ("fixed", 0)  # std 0.0007


def test_first_sight_and_shares():
    path = np.array([(20, 13), (19, 13), (18, 13), (17, 13), (16, 13)])
    assert _first_sight(path, [(16, 12)]) == 3  # (17, 13) sees (16, 12); the last cell is never sensed
    assert _first_sight(path, [(15, 13)]) is None
    assert same_share(np.array([1, 1, 2, 1])) == 0.75 and same_share(np.arange(5)) == 0.2


def test_agent_rules_first_partial_and_its_second():
    gens = np.arange(1, 301)
    best = np.full(300, 3500)
    classes = {10: "always-left", 20: "always-left", 30: "partial", 40: "partial", 300: "follows-first-token"}
    assert AgentRule.parse("first-partial", "x").pick(gens, best, classes) == 30
    assert FIRST_PARTIAL.pick(gens, best, {10: "always-left", 300: "other"}) == 100  # the last resort
    assert FIRST_PARTIAL.pick(gens[:50], best[:50], {10: "other"}) == 50
    assert second_agent1(PAPER_AGENT1) == FIRST_PARTIAL and second_agent1(FIRST_PARTIAL) == PAPER_AGENT1
    assert str(FIRST_PARTIAL) == "first-partial" and FIRST_PARTIAL.needs_fingerprints
    with pytest.raises(ValueError):
        FIRST_PARTIAL.pick(gens, best)


def test_basin_pairs_are_the_papers_four_and_a_fixed_sample():
    pairs = basin_pairs(30)
    assert pairs[:4] == list(BASIN_PAPER) and len(pairs) == 64 == len(set(pairs))
    assert pairs == basin_pairs(30) and all(1 <= a <= 30 and 1 <= b <= 30 for a, b in pairs)
    assert len(basin_pairs(5)) == 25  # a small maze: every pair


def test_the_median_first_generation_counts_a_run_that_never_got_there_as_later_than_any():
    from coordinator.study.report import median_generation

    assert median_generation([3, None, 5]) == "5"
    assert median_generation([3, None, None]) == "never"
    assert median_generation([4, 8]) == "6" and median_generation([]) == ""


def test_the_choice_rule_of_the_full_study():
    # cell, maze, checks_hold, runs, g1 med/min/max, g100 med/min/max, reached, first med, reproduced, second
    row = lambda name, ok, one, two, g100: [name, "m", ok, 8, "", "", "", g100, "", "", 0, "", one, two]
    assert choose_cell([row("default", 0, 9, 9, "2900"), row("a", 1, 4, 4, "3500"), row("b", 1, 5, 1, "4500")]) == "b"
    assert choose_cell([row("a", 1, 5, 4, "2000"), row("b", 1, 5, 6, "4500")]) == "b"  # then the second rule
    assert choose_cell([row("a", 1, 5, 4, "2000"), row("b", 1, 5, 4, "3500")]) == "b"  # then closest to 2900
    assert choose_cell([row("a", 1, 5, 4, "3000"), row("b", 1, 5, 4, "2800")]) == "a"  # then the first listed
    assert choose_cell([row("default", 0, 9, 9, "2900")]) is None
    # the selection screening's rule: only the cells that bring Agent 1 back compete (issue 38)
    assert choose_cell([row("a", 1, 4, 4, "3500"), row("b", 1, 5, 1, "4500")], among={"a"}) == "a"
    assert choose_cell([row("a", 1, 4, 4, "3500"), row("b", 1, 5, 1, "4500")], among=set()) is None


def test_agent1_is_brought_back_by_c3_and_c12_both_reproduced_for_its_rule():
    from coordinator.study.report import agent1_back

    def rows(cell, c3, c12, rule="generation:100"):
        return [[cell, "C3", rule, 0, 8, "", "", "", c3], [cell, "C12", rule, 0, 8, "", "", "", c12],
                [cell, "C3", "first-partial", 0, 8, "", "", "", "reproduced"]]
    table = rows("both", "reproduced", "reproduced") + rows("c3", "reproduced", "undecided") + \
        rows("none", "not reproduced", "not reproduced") + rows("other-rule", "reproduced", "reproduced", "last")
    assert agent1_back(table, "generation:100") == {"both"}


def test_a_run_fingerprinted_before_first_sight_choices_gets_them_and_nothing_else(tmp_path):
    """The kept full-study runs were fingerprinted before `dyn_first` existed: a study that
    judges them by the readings rules adds it from their agents' genomes, once."""
    import shutil

    from common.model.genome import load_genome
    from coordinator.ga.run import Writer
    from coordinator.study.run import StudyRun
    from coordinator.study.spec import load_study

    study = load_study(ROOT / "studies/reconstruction-full.toml")
    cell = study.cells[0]
    runs = tmp_path / "runs"
    shutil.copytree(ROOT / "docs/study/reconstruction-full/runs/s3c60-bar-3", runs / "s3c60-bar-3")
    before = dict(np.load(runs / "s3c60-bar-3/fingerprints.npz"))
    assert "dyn_first" not in before
    r = StudyRun(study, cell, 3, runs, Writer())
    assert r.finished()
    r.complete_dynamics()
    after = dict(np.load(runs / "s3c60-bar-3/fingerprints.npz"))
    assert set(after) - set(before) == {"dyn_first"}
    assert all(np.array_equal(before[k], after[k], equal_nan=before[k].dtype.kind == "f") for k in before)
    g2 = int(after["agent2"])
    k = list(after["dyn_gens"]).index(g2)
    want = agent_dynamics(load_genome(runs / f"s3c60-bar-3/best/gen_{g2:05d}.npz"), cell.run_spec(3))["first"]
    assert np.array_equal(after["dyn_first"][k], want)
    r.complete_dynamics()  # once: a second call changes nothing
    assert np.array_equal(np.load(runs / "s3c60-bar-3/fingerprints.npz")["dyn_first"], after["dyn_first"])
