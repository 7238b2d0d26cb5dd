"""The GA of docs/MODEL.md section 7: seeded, elitist, mutation-only."""
import numpy as np

from coordinator.ga.ga import GA, rank
from coordinator.spec import GASettings


def make(seed, **kw):
    return GA(GASettings(seed=seed, **kw), positions=30)


def test_same_seed_same_run_and_other_seed_differs():
    a, b, c = make(5, population=50), make(5, population=50), make(6, population=50)
    sa, sb, sc = a.init(), b.init(), c.init()
    assert np.array_equal(sa.given, sb.given) and not np.array_equal(sa.given, sc.given)
    fit = np.arange(50.0)
    na, nb = a.tell(sa, fit), b.tell(sb, fit)
    assert np.array_equal(a.population(na), b.population(nb)) and na.generation == 2
    for k in ("task1", "task2", "task3"):
        assert np.array_equal(a.arrangements(7)[k], b.arrangements(7)[k])


def test_initial_genes_follow_the_spec_ranges():
    pop = make(1, population=400).init().given
    assert np.abs(pop[:, :351]).max() <= 0.3 and np.abs(pop[:, :351]).max() > 0.29
    assert np.abs(pop[:, 351:]).max() <= 0.03 and np.abs(pop[:, 351:]).max() > 0.029


def test_elites_copied_and_offspring_mutated_from_elite_i_mod_10():
    ga = make(2, population=100, elites=10, mutation=0.01)
    s = ga.init()
    fit = np.random.default_rng(0).permutation(100).astype(float)
    order = ga.rank(s, fit)
    nxt = ga.tell(s, fit)
    elites = s.given[order[:10]]
    assert np.array_equal(nxt.parent_rows, order[:10]) and np.array_equal(nxt.parents, elites)
    assert np.array_equal(ga.population(nxt)[:10], elites)
    assert list(fit[order[:10]]) == sorted(fit, reverse=True)[:10]
    diff = ga.population(nxt)[10:] - elites[np.arange(90) % 10]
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


def test_ask_and_tell_once_each_and_the_state_is_frozen():
    """A generation asks once (every value its items carry) and is told once; a state is never
    changed, and a bred one's rows come from its parents alone, one by one or all at once."""
    import dataclasses

    import pytest

    ga = make(4, population=60, elites=6, mutation=0.02)
    s1 = ga.init()
    ask = ga.ask(s1)
    assert (ask.generation, ask.n, ask.seed, ask.trials, ask.parents, ask.bred_from) == (1, 60, 4, 10, None, 0)
    assert ask.given is s1.given and ask.arrangements["task1"].shape == (10,)
    s2 = ga.tell(s1, np.arange(60.0))
    ask2 = ga.ask(s2)
    assert ask2.given is None and ask2.bred_from == 1 and ask2.scale == 0.02 and ask2.parents.shape == (6, 360)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s2.given = np.zeros((60, 360))
    whole = ga.population(s2)
    assert np.array_equal(ga.rows(s2, [0, 17, 59]), whole[[0, 17, 59]])
    assert s2.given is None  # asking for rows computed nothing into the state
    per = GA(GASettings(seed=4, population=60, arrangements="per-genome"), positions=30)
    assert per.ask(per.init()).arrangements is None
    for a in (s1.given, s2.parents, s2.parent_rows):  # frozen in fact, not only its fields
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0


def test_one_elites_rule_the_tell_breeds_from_and_the_pool_confirms():
    """`GA.elites` is the rule (rank by the fitness, ties in the generation's seeded order, the
    first `elites`): the rows `tell` breeds from are exactly those, in that order."""
    ga = make(9, population=50, elites=5)
    s1 = ga.init()
    fitness = np.repeat(np.arange(10.0), 5)  # ties everywhere
    best = ga.elites(s1, fitness)
    assert len(best) == 5 and set(fitness[best]) == {9.0}
    s2 = ga.tell(s1, fitness)
    assert np.array_equal(s2.parent_rows, best) and np.array_equal(s2.parents, s1.given[best])
    assert np.array_equal(ga.rank(s1, fitness)[:5], best)


def test_offspring_are_the_parents_plus_the_generations_uniform_draws_row_by_row():
    """The mutation, as docs/MODEL.md section 7 defines it: child k (row E + k) is parent k mod E
    plus row k of rng_for(seed, generation, MUTATE).uniform(-scale, scale, (K, 360)), bit for bit,
    whatever rows an item rebuilds (common/evolve.py computes it in place)."""
    from common.evolve import MUTATE, offspring, rng_for

    rng = np.random.default_rng(4)
    for trial in range(60):
        e = int(rng.integers(1, 40))
        parents = rng.uniform(-3, 3, (e, 360))
        scale = float(rng.choice([0.01, 0.003, 2.5]))
        total = e + int(rng.integers(1, 200))
        kids = rng_for(9, trial, MUTATE).uniform(-scale, scale, size=(total - e, 360))
        want = np.concatenate([parents, parents[np.arange(total - e) % e] + kids])
        start = int(rng.integers(0, total))
        count = int(rng.integers(1, total - start + 1))
        assert np.array_equal(offspring(parents, 9, trial, scale, start, count), want[start:start + count]), trial
