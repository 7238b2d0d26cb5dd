"""An item computed on several threads of one process (common/compute.py `Cores`) gives the
same result body and agent-steps as on one: the kernel scores each genome alone and runs each
episode alone, whatever the cut."""
import numpy as np
import pytest

from common.compute import MIN_SHARE, Cores, prepare
from common.model.genome import random_genomes
from common.model.params import ModelParams
from common.wire.tmaze import DrawnArrangements, EpisodesPayload, GAPayload


@pytest.fixture(scope="module")
def cores():
    c = Cores(3)
    yield c
    c.close()


def _same(kind, body, cores):
    one, _ = prepare(kind, body)
    many, _ = prepare(kind, body, cores=cores)
    a, b = one(), many()
    assert a[0] == b[0] and a[1] == b[1]


@pytest.mark.parametrize("n", [1, 7, 50, 203])
def test_a_ga_item_on_three_threads_equals_one(cores, n):
    rng = np.random.default_rng(n)
    g = random_genomes(rng, n)
    shared = {"task1": rng.integers(1, 31, 10), "task2": rng.integers(1, 31, 10),
              "task3": rng.integers(1, 31, (10, 2))}
    _same("ga", GAPayload(g, shared, ModelParams(t_max=200)).encode(), cores)
    _same("ga", GAPayload(g, DrawnArrangements(5, 3, 17, 4), ModelParams(t_max=200, gate="each-arrival")).encode(),
          cores)


def test_an_episodes_item_on_three_threads_equals_one(cores):
    rng = np.random.default_rng(1)
    g = random_genomes(rng, 5)
    n = 400
    gi = np.sort(rng.integers(0, 5, n))  # runs of one genome: groups that share their prefix
    x0 = np.full((n, 12), 0.5)
    x0[::3] += rng.uniform(-0.3, 0.3, (len(x0[::3]), 12))  # and noisy episodes alone
    left, right = rng.integers(0, 31, n), rng.integers(0, 31, n)
    _same("episodes", EpisodesPayload(g, gi, left, right, x0, ModelParams(t_max=150)).encode(), cores)


def test_cuts_cover_the_item_at_allowed_points_only():
    c = Cores(4)
    try:
        assert c.cuts(5) == [0, 5]  # too small to share
        cuts = c.cuts(1000)
        assert cuts[0] == 0 and cuts[-1] == 1000 and len(cuts) == 17
        assert min(np.diff(cuts)) >= MIN_SHARE
        assert set(c.cuts(1000, [100, 700])) <= {0, 100, 700, 1000}
        assert Cores(1).cuts(1000) == [0, 1000]
    finally:
        c.close()
