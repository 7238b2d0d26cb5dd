"""The score's readings (docs/MODEL.md section 9): the task-3 gate (`gate`) and the crash count
(`crashes`) are run settings, and the kernel scores every combination exactly as the reference
(tests/reference.py) does, in the built-in maze and both shipped 3-wide mazes."""
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from itertools import product

import numpy as np
import pytest

import reference as ref
from common.model.constants import CRASH_COUNTS, GATES
from common.model.evaluate import evaluate_episodes, evaluate_population, trace_episode
from common.model.genome import load_genome, random_genomes
from common.model.maze import shipped_maze
from common.model.params import ModelParams
from common.settings import SettingsError
from coordinator.spec import RunSpec
from helpers import ROOT, reference_maze

MAZES = (None, "stem3-climb60-bar", "stem3-climb60-side")  # None: the built-in maze
ARR = {"task1": [2, 11, 27], "task2": [5, 16, 30], "task3": [[3, 20], [18, 4], [9, 9]]}
READINGS = list(product(GATES, CRASH_COUNTS))


def _candidates() -> np.ndarray:
    """Genomes of every kind a run meets: the spec's initial range, larger weights (saturation,
    many arm ends; a genome whose task-1 score is not positive while task 2's outweighs it is
    about one in a thousand of them), and evolved ones (the kept full study's agents and mutants
    of them)."""
    rng = np.random.default_rng(20261218)
    spec = random_genomes(rng, 300)
    wide = np.concatenate([rng.uniform(-w, w, size=(3000, 360)) for w in (1.0, 2.0)] +
                          [rng.uniform(-4.0, 4.0, size=(150, 360))])
    kept = sorted((ROOT / "docs/study/reconstruction-full/runs").glob("*/best/gen_*.npz"))
    evolved = np.array([load_genome(p) for p in kept])
    mutants = np.repeat(evolved, 3, axis=0) + rng.uniform(-0.3, 0.3, size=(3 * len(evolved), 360))
    return np.concatenate([spec, wide, evolved, mutants])


def _pick(maze) -> np.ndarray:
    """Up to two genomes of each pattern of (task 3 scored under each reading, per-contact changing
    task 1's score), chosen by the kernel; the tests then hold the kernel to the reference."""
    g = _candidates()
    scores = {r: evaluate_population(g, ARR, maze, ModelParams(gate=r[0], crashes=r[1]))[0] for r in READINGS}
    signature = np.stack([scores[r][:, 2] != 0 for r in READINGS] +
                         [scores[(GATES[0], CRASH_COUNTS[0])][:, 0] != scores[(GATES[0], CRASH_COUNTS[1])][:, 0]], 1)
    picked, seen = [], {}
    for i, sig in enumerate(map(bytes, signature.astype(np.uint8))):
        if seen.get(sig, 0) < 2:
            seen[sig] = seen.get(sig, 0) + 1
            picked.append(i)
    return g[picked]


def _reference_genome(args):
    """The reference's episodes (tasks 1-3 of ARR, under each crash count) and scores (under
    every reading) of one genome; each episode is run once and shared by the gates."""
    genome, name = args
    maze = None if name is None else shipped_maze(name)
    memo = {}
    run = ref.run_episode

    def episode(flat, left_pos=None, right_pos=None, crashes=CRASH_COUNTS[0]):
        key = (left_pos, right_pos, crashes)
        if key not in memo:
            memo[key] = run(flat, left_pos, right_pos, crashes=crashes,
                            **reference_maze(maze, left_pos or 0, right_pos or 0))
        return memo[key]

    ref.run_episode = episode
    try:
        scores = {r: ref.evaluate_genome(genome, ARR["task1"], ARR["task2"], [tuple(p) for p in ARR["task3"]],
                                         gate=r[0], crashes=r[1]) for r in READINGS}
        for pl, pr in ARR["task3"]:  # task 3's episodes, whether or not a gate ran them
            for c in CRASH_COUNTS:
                episode(genome, pl, pr, c)
    finally:
        ref.run_episode = run
    return scores, {k: (v["judgment"], v["steps"], v["crashes"], v["perceived"]["L"], v["perceived"]["R"])
                    for k, v in memo.items()}


@pytest.fixture(scope="module", params=MAZES, ids=lambda m: m or "built-in")
def workload(request):
    """(maze, genomes, the reference's scores and episodes of each genome) in one maze."""
    maze = None if request.param is None else shipped_maze(request.param)
    g = _pick(maze)
    # spawned, not forked: a fork of this process, whose other tests left Zenoh's and numba's
    # threads running, can copy a lock one of them holds and wait on it for ever
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        ref_out = list(pool.map(_reference_genome, [(x, request.param) for x in g]))
    return maze, g, ref_out


def test_the_workload_exercises_every_reading(workload):
    """Guard against a weak test, by the reference's own results: each gate runs task 3 for some
    genome and not for another, the gates disagree on some genome, and per-contact changes
    some crash count."""
    _, g, ref_out = workload
    ran = {r: np.array([s[r]["task3"] != 0 for s, _ in ref_out]) for r in READINGS}
    for r in READINGS:
        assert ran[r].any() and not ran[r].all(), r
    for c in CRASH_COUNTS:
        a, b, e = (ran[(gate, c)] for gate in GATES)
        assert (a != b).any() and (a != e).any(), c
    assert any(eps[(k[0], k[1], "per-step")][2] != n[2]
               for _, eps in ref_out for k, n in eps.items() if k[2] == "per-contact")
    assert len(g) >= 12


@pytest.mark.parametrize("reading", READINGS, ids=lambda r: f"{r[0]}/{r[1]}")
def test_population_scores_match_the_reference_under_every_reading(workload, reading):
    maze, g, ref_out = workload
    got, _ = evaluate_population(g, ARR, maze, ModelParams(gate=reading[0], crashes=reading[1]))
    want = np.array([[s[reading][k] for k in ("task1", "task2", "task3", "total")] for s, _ in ref_out])
    bad = np.flatnonzero((got != want).any(axis=1))
    assert not len(bad), f"{len(bad)} genomes differ, first: kernel {got[bad[0]]}, reference {want[bad[0]]}"


@pytest.mark.parametrize("crashes", CRASH_COUNTS)
def test_episodes_match_the_reference_under_each_crash_count(workload, crashes):
    """Every episode (judgment, steps, crashes, tokens perceived), batched and traced."""
    maze, g, ref_out = workload
    rows = [(i, k[0] or 0, k[1] or 0, e) for i, (_, eps) in enumerate(ref_out) for k, e in eps.items()
            if k[2] == crashes]
    p = ModelParams(crashes=crashes)
    res = evaluate_episodes(g, [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows], maze=maze, params=p)
    names = ("none", "left", "right")
    got = [(names[j], int(s), int(c), bool(q & 1), bool(q & 2))
           for j, s, c, q in zip(res.judgment, res.steps, res.crashes, res.perceived)]
    assert got == [r[3] for r in rows]
    for i, left, right, want in rows[::7]:
        t = trace_episode(g[i], left, right, maze=maze, params=p)
        assert (t["judgment"], t["steps"], t["crashes"], t["perceived"]["L"], t["perceived"]["R"]) == want


def test_the_crash_count_changes_no_trajectory_and_counts_contacts(workload):
    """Per-contact counts a run of refused moves once: never more crashes than per-step, none
    exactly when per-step has none, and the same path (the count is no input of the agent)."""
    maze, g, _ = workload
    rng = np.random.default_rng(5)
    n = 400
    gi, left, right = rng.integers(0, len(g), n), rng.integers(0, 31, n), rng.integers(0, 31, n)
    x0 = 0.5 + rng.uniform(-0.5, 0.5, (n, 12))
    step, contact = (evaluate_episodes(g, gi, left, right, x0, maze, ModelParams(crashes=c)) for c in CRASH_COUNTS)
    assert (step.judgment == contact.judgment).all() and (step.steps == contact.steps).all()
    assert (contact.crashes <= step.crashes).all() and ((contact.crashes > 0) == (step.crashes > 0)).all()
    assert (contact.crashes < step.crashes).any()
    assert (2 * contact.crashes <= step.steps + 1).all()  # a contact needs a free step before it


# ------------------------------------------------------------------------------ the settings

def test_the_readings_are_run_settings_with_todays_values_as_defaults():
    spec = RunSpec()
    assert (spec.model.gate, spec.model.crashes) == ("each-positive", "per-step")
    assert "gate" not in spec.to_json()["model"] and "crashes" not in spec.to_json()["model"]
    other = spec.with_flat({"gate": "each-arrival", "crashes": "per-contact"})
    assert other.to_json()["model"]["gate"] == "each-arrival" and other.hash() != spec.hash()
    assert RunSpec.from_json(other.to_json()) == other and RunSpec.from_json(spec.to_json()) == spec
    assert spec.with_flat(other.flat()) == other
    for bad in ({"gate": "both"}, {"crashes": "per-touch"}, {"gate": 1}):
        with pytest.raises(SettingsError, match="gate|crashes"):
            spec.with_flat(bad)


def test_the_flags_and_their_help_name_each_reading():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "coordinator", "run", "--help"], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert "--gate {each-positive,sum-positive,each-arrival}" in out
    assert "--crashes {per-step,per-contact}" in out
    bad = subprocess.run([sys.executable, "-m", "coordinator", "run", "--crashes", "often"], capture_output=True,
                         text=True, cwd=ROOT)
    assert bad.returncode == 2 and "--crashes" in bad.stderr.splitlines()[-1]


def test_the_lowest_score_bound_follows_the_crash_count():
    """A worker's result is checked against what the score allows: per contact, at most every
    other step of a trial is a crash."""
    assert ModelParams().task_range(10)[0] == 10 * -5 * 500
    assert ModelParams(crashes="per-contact").task_range(10)[0] == 10 * -5 * 250
