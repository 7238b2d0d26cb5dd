"""The GA of docs/MODEL.md section 7: seeded, elitist, mutation-only."""
import numpy as np

from coordinator.ga.ga import GA, rank
from coordinator.spec import GASettings


def make(seed, **kw):
    return GA(GASettings(seed=seed, **kw), positions=30)


def test_same_seed_same_run_and_other_seed_differs():
    a, b, c = make(5, population=50), make(5, population=50), make(6, population=50)
    sa, sb, sc = a.init(), b.init(), c.init()
    assert np.array_equal(sa.population, sb.population) and not np.array_equal(sa.population, sc.population)
    fit = np.arange(50.0)
    na, _ = a.tell(sa, fit)
    nb, _ = b.tell(sb, fit)
    assert np.array_equal(na.population, nb.population) and na.generation == 2
    for k in ("task1", "task2", "task3"):
        assert np.array_equal(a.arrangements(7)[k], b.arrangements(7)[k])


def test_initial_genes_follow_the_spec_ranges():
    pop = make(1, population=400).init().population
    assert np.abs(pop[:, :351]).max() <= 0.3 and np.abs(pop[:, :351]).max() > 0.29
    assert np.abs(pop[:, 351:]).max() <= 0.03 and np.abs(pop[:, 351:]).max() > 0.029


def test_elites_copied_and_offspring_mutated_from_elite_i_mod_10():
    ga = make(2, population=100, elites=10, mutation=0.01)
    s = ga.init()
    fit = np.random.default_rng(0).permutation(100).astype(float)
    nxt, order = ga.tell(s, fit)
    elites = s.population[order[:10]]
    assert np.array_equal(nxt.population[:10], elites)
    assert list(fit[order[:10]]) == sorted(fit, reverse=True)[:10]
    diff = nxt.population[10:] - elites[np.arange(90) % 10]
    assert np.abs(diff).max() <= 0.01 and np.abs(diff).max() > 0.009
    assert (np.abs(diff) > 0).all()


def test_ties_broken_at_random_but_seeded():
    fit = np.zeros(30)
    o1 = rank(np.random.default_rng(1), fit)
    o2 = rank(np.random.default_rng(1), fit)
    o3 = rank(np.random.default_rng(2), fit)
    assert np.array_equal(o1, o2) and not np.array_equal(o1, o3)
    assert sorted(o1) == list(range(30))
    # fitness still dominates the tie-break
    fit2 = np.arange(30.0)
    assert rank(np.random.default_rng(3), fit2)[0] == 29


def test_arrangements_cover_positions_1_to_30():
    ga = make(3)
    seen = np.concatenate([np.concatenate([ga.arrangements(g)["task1"], ga.arrangements(g)["task3"].ravel()])
                           for g in range(1, 60)])
    assert seen.min() == 1 and seen.max() == 30
    a = ga.arrangements(1)
    assert a["task1"].shape == (10,) and a["task3"].shape == (10, 2)
