"""Self-checks of the slow reference (tests/reference.py) against hand-derived facts of the spec."""

import os
import sys
import warnings

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reference as ref  # noqa: E402


# --------------------------------------------------------------------------- genome builders
def make_genome(W1=None, b1=None, W2=None, b2=None, eta=None):
    W1 = [[0.0] * 12 for _ in range(12)] if W1 is None else W1
    b1 = [0.0] * 12 if b1 is None else b1
    W2 = [[0.0] * 12 for _ in range(15)] if W2 is None else W2
    b2 = [0.0] * 15 if b2 is None else b2
    eta = [0.0] * 9 if eta is None else eta
    return ref.pack_genome(W1, b1, W2, b2, eta)


def bias_genome(motor, value=1000.0):
    b2 = [0.0] * 15
    b2[motor] = value
    return make_genome(b2=b2)


def navigator_genome(prefer="right"):
    """h == 0 exactly (b1 = -1000), so h'[k] = 0.7 * s[k].  Policy (prefer="right"):
    cell above free -> forward; above occupied and right free -> right; else left.
    prefer="left" is the mirror image (uses the left sensor k=3)."""
    pref, other, side_sensor = (2, 1, 5) if prefer == "right" else (1, 2, 3)
    b1 = [-1000.0] * 12
    W2 = [[0.0] * 12 for _ in range(15)]
    b2 = [0.0] * 15
    b2[0] = 5.0
    W2[0][1] = -20.0  # forward unless the cell above (k=1) is occupied
    b2[other] = -3.0
    W2[other][1] = 10.0  # other side: 4 when above occupied
    W2[pref][1] = 10.0  # preferred side: 7 when above occupied ...
    W2[pref][side_sensor] = -20.0  # ... unless the cell on that side is occupied
    return make_genome(b1=b1, W2=W2, b2=b2)


# --------------------------------------------------------------------------- maze and tokens
def test_default_grid_shape_and_cells():
    g = ref.default_grid()
    assert len(g) == 56 and all(len(row) == 27 for row in g)
    for r in range(56):
        for c in range(27):
            interior = (1 <= r <= 3 and 1 <= c <= 25) or (4 <= r <= 54 and 11 <= c <= 15)
            assert g[r][c] == (0 if interior else 1), (r, c)
    assert sum(v == 0 for row in g for v in row) == 3 * 25 + 51 * 5
    assert all(g[0][c] == 1 and g[55][c] == 1 for c in range(27))
    assert all(g[r][0] == 1 and g[r][26] == 1 for r in range(56))
    assert g[4][10] == 1 and g[4][11] == 0 and g[4][15] == 0 and g[4][16] == 1
    assert g[54][13] == 0 and g[1][1] == 0 and g[3][25] == 0
    g[1][1] = 7
    assert ref.default_grid()[1][1] == 0  # fresh copy each call


def test_token_cells():
    by = ref.token_cells_by_name(1, 30)
    assert by["L"] == {(5, 12), (5, 13)}
    assert by["R"] == {(34, 13), (34, 14)}
    assert ref.token_cells(7, 7) == {(11, 12), (11, 13), (11, 14)}
    assert ref.token_cells(None, None) == set()
    assert ref.token_cells_by_name(None, 2) == {"L": set(), "R": {(6, 13), (6, 14)}}
    for bad in (0, 31, 2.5):
        with pytest.raises(ValueError):
            ref.token_cells(bad, None)


def test_genome_layout_roundtrip():
    flat = [float(i) for i in range(360)]
    W1, b1, W2, b2, eta = ref.unpack_genome(flat)
    assert W1[0][1] == 1.0 and W1[1][0] == 12.0 and W1[11][11] == 143.0
    assert b1 == [float(v) for v in range(144, 156)]
    assert W2[0][0] == 156.0 and W2[14][11] == 335.0
    assert b2[0] == 336.0 and b2[14] == 350.0
    assert eta == [float(v) for v in range(351, 360)]
    assert ref.pack_genome(W1, b1, W2, b2, eta) == flat
    named = {"W1": np.arange(144.0).reshape(12, 12), "b1": np.arange(144.0, 156), "W2":
             np.arange(156.0, 336).reshape(15, 12), "b2": np.arange(336.0, 351), "eta": np.arange(351.0, 360)}
    assert ref.flatten_genome(named) == flat
    with pytest.raises(ValueError):
        ref.flatten_genome(flat[:-1])


# --------------------------------------------------------------------------- sigmoid
def test_sigmoid_saturates_quietly():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ref.sigmoid(-1e6) == 0.0
        assert ref.sigmoid(1e6) == 1.0
        assert ref.sigmoid(-1e308) == 0.0 and ref.sigmoid(1e308) == 1.0
        assert ref.sigmoid(float("inf")) == 1.0 and ref.sigmoid(float("-inf")) == 0.0
        assert ref.sigmoid(np.float64(-1e6)) == 0.0
        assert ref.sigmoid(0.0) == 0.5
        assert ref.sigmoid(2.0, beta=0.5) == 1.0 / (1.0 + np.exp(-1.0))
        assert 0.0 < ref.sigmoid(-700.0) < 1e-300


# --------------------------------------------------------------------------- episodes
def test_forward_bias_walks_up_then_crashes_into_top_wall():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = ref.run_episode(bias_genome(0))
    to_row1 = 54 - 1
    assert res["positions"][:to_row1 + 1] == [(r, 13) for r in range(54, 0, -1)]
    assert res["positions"][-1] == (1, 13)
    assert res["judgment"] == "none"
    assert res["steps"] == 500 and len(res["positions"]) == 501 and len(res["motor"]) == 500
    assert res["crashes"] == 500 - to_row1
    assert res["perceived"] == {"L": False, "R": False}
    assert all(m == [1.0, 0.5, 0.5] for m in res["motor"])


def test_zero_genome_ties_go_forward():
    res = ref.run_episode(make_genome(), T=60)
    assert all(m == [0.5, 0.5, 0.5] for m in res["motor"])
    assert res["positions"][-1] == (1, 13) and res["crashes"] == 60 - 53


def test_right_bias_crashes_into_stem_right_wall():
    res = ref.run_episode(bias_genome(2))
    assert res["positions"][:3] == [(54, 13), (54, 14), (54, 15)]
    assert set(res["positions"][3:]) == {(54, 15)}
    assert res["crashes"] == 498 and res["judgment"] == "none" and res["steps"] == 500


def test_left_bias_crashes_into_stem_left_wall():
    res = ref.run_episode(bias_genome(1), T=10)
    assert res["positions"][-1] == (54, 11) and res["crashes"] == 8


def test_navigator_reaches_right_end():
    res = ref.run_episode(navigator_genome())
    expected = [(r, 13) for r in range(54, 0, -1)] + [(1, c) for c in range(14, 26)]
    assert res["positions"] == expected
    assert res["judgment"] == "right" and res["steps"] == 53 + 12 and res["crashes"] == 0


def test_mirror_navigator_reaches_left_end():
    res = ref.run_episode(navigator_genome("left"))
    expected = [(r, 13) for r in range(54, 0, -1)] + [(1, c) for c in range(12, 0, -1)]
    assert res["positions"] == expected
    assert res["judgment"] == "left" and res["steps"] == 53 + 12 and res["crashes"] == 0
    # a custom token cell at (1, 12) blocks the way left -> right side taken, then oscillation
    res = ref.run_episode(navigator_genome("left"), L_cells=[(1, 12)], T=100)
    assert res["perceived"] == {"L": True, "R": False}
    assert res["judgment"] == "none" and res["crashes"] == 0
    assert set(res["positions"][54:]) == {(1, 13), (1, 14)}


def test_navigator_detours_around_tokens():
    res = ref.run_episode(navigator_genome(), right_pos=10)  # R cells (14,13),(14,14)
    assert res["positions"][:42] == [(r, 13) for r in range(54, 14, -1)] + [(15, 14), (15, 15)]
    assert res["positions"][-1] == (1, 25) and res["crashes"] == 0
    assert res["perceived"] == {"L": False, "R": True}


def test_perceived_flags_and_token_blocks():
    res = ref.run_episode(make_genome(), left_pos=1)  # forward by ties, L at (5,12),(5,13)
    assert res["perceived"] == {"L": True, "R": False}
    assert res["positions"][-1] == (6, 13) and res["crashes"] == 500 - 48

    res = ref.run_episode(make_genome(), left_pos=1, right_pos=1)
    assert res["perceived"] == {"L": True, "R": True}

    res = ref.run_episode(bias_genome(2), T=50, left_pos=30, right_pos=30)  # stuck at (54,15)
    assert res["perceived"] == {"L": False, "R": False}

    # R at (2,25): seen from (1,24). L at (2,26) (in the wall) is only in the window after the
    # final move, i.e. never at the start of a step -> not perceived.
    res = ref.run_episode(navigator_genome(), L_cells={(2, 26)}, R_cells={(2, 25)})
    assert res["judgment"] == "right"
    assert res["perceived"] == {"L": False, "R": True}

    # a token outside every sensor window along the path stays unperceived
    res = ref.run_episode(navigator_genome(), L_cells={(20, 11)})
    assert res["perceived"] == {"L": False, "R": False}
    res = ref.run_episode(navigator_genome(), L_cells={(20, 12)})
    assert res["perceived"] == {"L": True, "R": False}


def _numpy_episode(genome, x0, T, tokens, beta=1.0, mu=0.3):
    """Independent vectorised rewrite (tolerance check of indices and layout)."""
    g = np.asarray(genome, dtype=np.float64)
    W1 = g[:144].reshape(12, 12).copy()
    b1 = g[144:156]
    W2 = g[156:336].reshape(15, 12)
    b2 = g[336:351]
    eta = g[351:360]
    grid = np.array(ref.default_grid())
    for (r, c) in tokens:
        grid[r, c] = 1
    x = np.asarray(x0, dtype=np.float64)
    pos = np.array([54, 13])
    positions, motors = [tuple(pos)], []
    for _ in range(T):
        s = grid[pos[0] - 1:pos[0] + 2, pos[1] - 1:pos[1] + 2].ravel().astype(float)
        h = 1.0 / (1.0 + np.exp(-beta * (W1 @ x + b1)))
        hp = h.copy()
        hp[:9] = (1 - mu) * s + mu * h[:9]
        o = 1.0 / (1.0 + np.exp(-beta * (W2 @ hp + b2)))
        W1[:9] += np.outer(eta * (s - h[:9]), x)
        motors.append(o[:3].copy())
        new = pos + np.array([(-1, 0), (0, -1), (0, 1)][int(np.argmax(o[:3]))])
        if grid[new[0], new[1]] == 0:
            pos = new
        positions.append(tuple(int(v) for v in pos))
        x = o[3:]
        if pos[1] in (1, 25) and 1 <= pos[0] <= 3:
            break
    return positions, np.array(motors)


def test_matches_independent_numpy_rewrite():
    rng = np.random.default_rng(12345)
    for trial in range(3):
        genome = rng.uniform(-3.0, 3.0, 360)
        genome[351:] = rng.uniform(-0.5, 0.5, 9)
        x0 = 0.5 + rng.uniform(-0.5, 0.5, 12)
        pl, pr = int(rng.integers(1, 31)), int(rng.integers(1, 31))
        res = ref.run_episode(genome, left_pos=pl, right_pos=pr, x0=x0, T=200)
        positions, motors = _numpy_episode(genome, x0, 200, ref.token_cells(pl, pr))
        assert res["positions"] == positions
        np.testing.assert_allclose(np.array(res["motor"]), motors, rtol=0, atol=1e-12)


def test_x0_and_genome_not_mutated():
    genome = list(np.random.default_rng(1).uniform(-0.3, 0.3, 360))
    genome[351:] = [0.5] * 9
    copy = list(genome)
    r1 = ref.run_episode(genome, T=30)
    r2 = ref.run_episode(genome, T=30)
    assert genome == copy and r1 == r2  # plastic weights reset each episode


# --------------------------------------------------------------------------- scores
def _result(judgment, L, R, crashes):
    return {"judgment": judgment, "perceived": {"L": L, "R": R}, "crashes": crashes}


def test_score_trial_arithmetic():
    assert ref.score_trial(1, _result("left", True, False, 0)) == 150
    assert ref.score_trial(1, _result("right", True, True, 2)) == 40
    assert ref.score_trial(1, _result("left", False, True, 3)) == 85
    assert ref.score_trial(2, _result("right", False, True, 1)) == 145
    assert ref.score_trial(2, _result("left", True, False, 0)) == 0
    assert ref.score_trial(2, _result("none", False, False, 447)) == -2235
    assert ref.score_trial(3, _result("left", True, True, 0)) == 150
    assert ref.score_trial(3, _result("right", True, False, 0)) == 100
    assert ref.score_trial(3, _result("none", True, True, 4)) == 30
    with pytest.raises(ValueError):
        ref.score_trial(4, _result("left", True, True, 0))


def test_evaluate_genome_and_task3_gate():
    nav = navigator_genome()
    out = ref.evaluate_genome(nav, [1, 5, 30], [2, 15, 30], [(10, 5), (5, 10), (7, 7)])
    # task 1: L perceived, detour right -> right end (wrong): 50 each; task 2: 150 each;
    # task 3: (10,5) both seen 150, (5,10) L hidden behind the col-15 detour 100, (7,7) 150
    assert out == {"task1": 150, "task2": 450, "task3": 400, "total": 1000}

    zero = ref.evaluate_genome(make_genome(), [1], [1], [(1, 1)], T=100)
    assert zero["task1"] < 0 and zero["task3"] == 0
    assert zero["total"] == zero["task1"] + zero["task2"]

    # gate is on the task scores, not the trial results: task 2 empty -> score 0 -> no task 3
    gated = ref.evaluate_genome(nav, [1], [], [(10, 5)])
    assert gated == {"task1": 50, "task2": 0, "task3": 0, "total": 50}
