"""An item computed as pieces on several threads (common/compute.py `Job`, cut by `cuts`) gives
the same result body and agent-steps as in one piece, whatever order the pieces run in: the
kernel scores each genome alone and runs each episode alone."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from common.compute import MIN_SHARE, cuts, prepare
from common.model.genome import random_genomes
from common.model.params import ModelParams
from common.wire.tmaze import DrawnArrangements, EpisodesPayload, GAPayload


def _same(kind, body):
    one = prepare(kind, body)
    many = prepare(kind, body, threads=3)
    assert len(one.pieces) == 1
    with ThreadPoolExecutor(3) as pool:  # the pieces at once, the last ones first
        futures = [pool.submit(f) for f in reversed(many.pieces)]
        parts = [f.result() for f in reversed(futures)]
    a, b = one.run(), many.combine(parts)
    assert a[0] == b[0] and a[1] == b[1]
    return len(many.pieces)


@pytest.mark.parametrize("n", [1, 7, 50, 203])
def test_a_ga_item_in_pieces_equals_one(n):
    rng = np.random.default_rng(n)
    g = random_genomes(rng, n)
    shared = {"task1": rng.integers(1, 31, 10), "task2": rng.integers(1, 31, 10),
              "task3": rng.integers(1, 31, (10, 2))}
    pieces = _same("ga", GAPayload(g, shared, ModelParams(t_max=200)).encode())
    _same("ga", GAPayload(g, DrawnArrangements(5, 3, 17, 4), ModelParams(t_max=200, gate="each-arrival")).encode())
    assert (pieces > 1) == (n > MIN_SHARE)


def test_an_episodes_item_in_pieces_equals_one():
    rng = np.random.default_rng(1)
    g = random_genomes(rng, 5)
    n = 400
    gi = np.sort(rng.integers(0, 5, n))  # runs of one genome: groups that share their prefix
    x0 = np.full((n, 12), 0.5)
    x0[::3] += rng.uniform(-0.3, 0.3, (len(x0[::3]), 12))  # and noisy episodes alone
    left, right = rng.integers(0, 31, n), rng.integers(0, 31, n)
    assert _same("episodes", EpisodesPayload(g, gi, left, right, x0, ModelParams(t_max=150)).encode()) > 1


def test_cuts_are_guided_cover_the_item_and_fall_on_allowed_points_only():
    assert cuts(5, 4) == [0, 5] and cuts(1000, 1) == [0, 1000]  # too small to share; one thread
    at = cuts(1000, 2)
    sizes = np.diff(at)
    assert at[0] == 0 and at[-1] == 1000 and len(at) > 5
    assert min(sizes[:-1]) >= MIN_SHARE and all(np.diff(sizes[:-1]) <= 0)  # large pieces first
    assert set(cuts(1000, 2, np.array([100, 700]))) <= {0, 100, 700, 1000}
