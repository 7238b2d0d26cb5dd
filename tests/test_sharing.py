"""Shared prefixes (docs/MODEL.md section 11): consecutive episodes of one genome and one initial
input run their steps before a token is in view once, and no outcome changes for it."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from common.evolve import arrangements
from common.model.evaluate import evaluate_episodes, score_population
from common.model.genome import load_genome, random_genomes
from common.model.maze import shipped_maze, shipped_names
from common.model.params import ModelParams
from helpers import ROOT

MAZES = {name: shipped_maze(name) for name in shipped_names()}
EVOLVED = np.array([load_genome(p) for p in sorted((ROOT / "docs/study/reconstruction-full/runs").glob("*/best/*.npz"))])


def _genomes(rng, n):
    """Spec-scale, large and evolved genomes (mutated a little), mixed."""
    g = random_genomes(rng, n)
    g[n // 3: 2 * n // 3] = rng.uniform(-2.0, 2.0, (2 * n // 3 - n // 3, 360))
    k = n - 2 * n // 3
    g[2 * n // 3:] = EVOLVED[rng.integers(0, len(EVOLVED), k)] + rng.uniform(-0.02, 0.02, (k, 360))
    return g


def _same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("judgment", "steps", "crashes", "perceived")) \
        and a.agent_steps == b.agent_steps


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), maze=st.sampled_from(sorted(MAZES)), crashes=st.sampled_from(
    ["per-step", "per-contact"]), n=st.integers(1, 120), runs=st.integers(1, 8), inputs=st.integers(1, 3))
def test_branching_never_changes_an_outcome(seed, maze, crashes, n, runs, inputs):
    """Any episodes: runs of consecutive episodes of one genome and one of a few initial inputs
    (so that trunks of every size form, and break where the genome or input changes), every
    condition, Positions anywhere; shared or not, every outcome is the same."""
    rng = np.random.default_rng(seed)
    m = MAZES[maze]
    g = _genomes(rng, 6)
    xs = np.vstack([np.full(12, 0.5), 0.5 + rng.uniform(-0.5, 0.5, (inputs - 1, 12))])
    cut = np.sort(rng.integers(0, n, runs - 1))
    owner = np.searchsorted(cut, np.arange(n), side="right")  # episode -> its run
    gi = rng.integers(0, len(g), runs)[owner]
    x0 = xs[rng.integers(0, inputs, runs)][owner]
    left = np.where(rng.random(n) < 0.7, rng.integers(1, m.positions + 1, n), 0)
    right = np.where(rng.random(n) < 0.7, rng.integers(1, m.positions + 1, n), 0)
    p = ModelParams(crashes=crashes)
    shared = evaluate_episodes(g, gi, left, right, x0, m, p, share=True)
    alone = evaluate_episodes(g, gi, left, right, x0, m, p, share=False)
    assert _same(shared, alone)
    assert shared.simulated <= alone.simulated == alone.agent_steps


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), maze=st.sampled_from(sorted(MAZES)),
       gate=st.sampled_from(["each-positive", "sum-positive", "each-arrival"]),
       crashes=st.sampled_from(["per-step", "per-contact"]), per_genome=st.booleans())
def test_a_population_scores_the_same_shared_or_not(seed, maze, gate, crashes, per_genome):
    from common.evolve import genome_arrangements

    rng = np.random.default_rng(seed)
    g = _genomes(rng, 60)
    m = MAZES[maze]
    arr = genome_arrangements(seed, 1, 10, m.positions, 0, 60) if per_genome else arrangements(seed, 1, 10, m.positions)
    p = ModelParams(gate=gate, crashes=crashes)
    a, b = score_population(g, arr, m, p, share=True), score_population(g, arr, m, p, share=False)
    assert np.array_equal(a.scores, b.scores) and a.agent_steps == b.agent_steps
    assert a.simulated < b.simulated == b.agent_steps


def test_noisy_episodes_share_nothing_and_noiseless_ones_do():
    """Every episode its own initial input: nothing to share, every step simulated; the same
    conditions without noise: one trunk, far fewer steps."""
    rng = np.random.default_rng(1)
    g = EVOLVED[:4]
    n = 4 * 61
    gi = np.repeat(np.arange(4), 61)
    pos = np.arange(1, 31)
    left = np.tile(np.concatenate([[0], pos, np.zeros(30, int)]), 4)
    right = np.tile(np.concatenate([[0], np.zeros(30, int), pos]), 4)
    m = MAZES["stem3-climb60-bar"]
    noisy = evaluate_episodes(g, gi, left, right, 0.5 + rng.uniform(-0.5, 0.5, (n, 12)), m)
    assert noisy.simulated == noisy.agent_steps
    clean = evaluate_episodes(g, gi, left, right, None, m)
    assert clean.simulated < 0.7 * clean.agent_steps
    assert _same(clean, evaluate_episodes(g, gi, left, right, None, m, share=False))


def test_a_trial_whose_token_is_never_in_view_takes_the_trunks_outcome():
    """A genome that stalls below the tokens: every trial is its no-token episode, unperceived,
    and the trunk is simulated once for all of them."""
    from common.model.evaluate import trace_episode

    m = MAZES["stem3-climb60-bar"]
    g = random_genomes(np.random.default_rng(3), 400)
    none = evaluate_episodes(g, np.arange(400), 0, 0, maze=m)
    lowest = [min(r for r, _ in trace_episode(g[i], maze=m)["positions"]) if none.steps[i] == 500 else 0
              for i in range(400)]
    stall = int(np.flatnonzero(np.array(lowest) > 36)[0])  # never within a row of Position 30's token (rows 34-35)
    k = 20
    res = evaluate_episodes(g[stall:stall + 1], np.zeros(k, int), np.arange(1, k + 1), np.zeros(k, int), maze=m)
    assert not res.perceived.any()
    assert (res.steps == 500).all() and (res.judgment == 0).all() and (res.crashes == none.crashes[stall]).all()
    assert res.simulated == 500 and res.agent_steps == k * 500


def _first_in_view(positions, cells):
    """The first step whose window (before the move) holds one of `cells`; None if none does."""
    for t, (r, c) in enumerate(positions):
        if any(abs(tr - r) <= 1 and abs(tc - c) <= 1 for tr, tc in cells):
            return t
    return None


def _token_cells(m, t, p):
    off, cnt = m.offsets_array()
    return [(int(m.anchor[0]) + p - 1 + int(off[t, k, 0]), int(m.anchor[1]) + int(off[t, k, 1])) for k in range(cnt[t])]


def test_a_pair_follows_its_first_tokens_trial_until_its_second_token_is_in_view():
    """A group of token L at Position a and the pair (L at a, R at b < a): the pair is that
    trial's kid, so it is simulated only from the step its R first enters the window of the
    single-token trial's path (steps counted from the traced episodes)."""
    from common.model.evaluate import trace_episode

    m = MAZES["stem3-climb60-bar"]
    checked = 0
    for g in EVOLVED[::7]:
        for a, b in ((25, 10), (30, 2), (12, 11)):
            single = trace_episode(g, a, 0, maze=m)
            pair = trace_episode(g, a, b, maze=m)
            s_a = _first_in_view(single["positions"], _token_cells(m, 0, a))
            s_b = _first_in_view(single["positions"][:-1], _token_cells(m, 1, b))
            if s_a is None or s_b is None or _first_in_view(single["positions"], _token_cells(m, 1, b)) <= s_a:
                continue
            res = evaluate_episodes(g[None], [0, 0], [a, a], [0, b], maze=m)
            assert res.simulated == single["steps"] + pair["steps"] - s_b
            assert _same(res, evaluate_episodes(g[None], [0, 0], [a, a], [0, b], maze=m, share=False))
            checked += 1
    assert checked >= 5


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), maze=st.sampled_from(sorted(MAZES)), crashes=st.sampled_from(
    ["per-step", "per-contact"]), k=st.integers(1, 8))
def test_fingerprint_like_groups_give_every_outcome_alone(seed, maze, crashes, k):
    """A genome's no-token trial, one-token trials at a few Positions and every pair of them, in
    a shuffled order (so a pair's one-token trial may come before or after it, or be missing),
    shared or not: the same outcomes."""
    rng = np.random.default_rng(seed)
    m = MAZES[maze]
    g = _genomes(rng, 3)
    pos = rng.choice(np.arange(1, m.positions + 1), size=min(k, m.positions), replace=False)
    conds = [(0, 0)] + [(p, 0) for p in pos] + [(0, p) for p in pos] + [(a, b) for a in pos for b in pos]
    conds = [conds[i] for i in rng.permutation(len(conds)) if rng.random() < 0.85]
    gi = np.repeat(np.arange(3), len(conds))
    left = np.tile([a for a, _ in conds], 3)
    right = np.tile([b for _, b in conds], 3)
    p = ModelParams(crashes=crashes)
    shared = evaluate_episodes(g, gi, left, right, None, m, p, share=True)
    alone = evaluate_episodes(g, gi, left, right, None, m, p, share=False)
    assert _same(shared, alone)
    assert shared.simulated <= alone.simulated
