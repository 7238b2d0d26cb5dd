"""The pool client: a batch of work submitted once, its results back in unit order whatever
order the items come in, each part told once it is in, and the same results computed in
process; the T-maze work (GA rows as genomes or as offspring, episodes) scores what the kernel
scores."""
from types import SimpleNamespace

import numpy as np
import pytest

from common.evolve import offspring
from common.model.evaluate import evaluate_population, evaluate_episodes
from common.model.genome import random_genomes
from common.model.maze import builtin_maze
from common.model.params import ModelParams
from common.wire.envelope import Item, Result
from common.wire.tmaze import DrawnArrangements, EpisodesPayload, EpisodeWork, GAWork
from coordinator.inprocess import pool_client
from coordinator.pool.client import PoolClient
from coordinator.pool.batch import Evaluator as BaseEvaluator
from coordinator.pool.policy import ItemPolicy
from coordinator.pool.queue import WorkQueue


class Squares:
    """A toy Work: unit u's result is u * u + 1 (and its negation from a liar)."""

    kind, blobs = "test", {}

    def __init__(self, n, max_units=100_000, lie=False):
        self.n, self.max_units, self.lie = n, max_units, lie

    def body(self, start, count):
        return f"{start}:{count}".encode()

    def blank(self):
        return {"v": np.full(self.n, -1, dtype=np.int64)}

    def read(self, data):
        return {"v": np.array([int(x) for x in data.split(b",")], dtype=np.int64)}


def squares(body: bytes, sign: int = 1) -> bytes:
    start, count = map(int, body.decode().split(":"))
    return ",".join(str(sign * (u * u + 1)) for u in range(start, start + count)).encode()


class Evaluator(BaseEvaluator):
    def __init__(self):
        self.items = []

    def compute(self, kind, body, fetch):
        self.items.append(body.decode())
        return squares(body), 10 * int(body.decode().split(":")[1])

    def units(self, kind, body):
        return body.split(b",")


def test_results_come_back_in_unit_order_and_each_part_once():
    q = WorkQueue("job", ItemPolicy(recheck=0.0, min_units=2))
    client = PoolClient(SimpleNamespace(queue=q), None)
    told, progress = [], []
    sub = client.submit(Squares(20), "toy", parts=[3, 7, 10],
                        part_done=lambda k, rows: told.append((k, rows["v"].copy())),
                        progress=lambda done, n: progress.append((done, n)))
    items = []
    for w in range(20):  # new identities hold one item each: every range is out before any result
        if sub.batch.next_start == 20:
            break  # (after that a newcomer gets a copy of one)
        items.append((f"w{w}", Item.decode(q.request(f"w{w}", 0.0))))
    assert len(items) > 3 and not sub.finished
    for w, it in reversed(items):  # results in the reverse order of the units
        res = Result("job", it.item, it.batch, it.lease, "ok", agent_steps=5, elapsed_s=0.01, body=squares(it.body))
        assert q.result(res, 0.1)
    assert sub.finished and sub.agent_steps == 5 * len(items) and sub.items == len(items)
    assert np.array_equal(sub.results["v"], np.arange(20) ** 2 + 1)
    assert sorted(k for k, _ in told) == [0, 1, 2]  # each part once, with its own rows
    assert all(np.array_equal(rows, np.arange(lo, hi) ** 2 + 1) for (k, rows), (lo, hi)
               in zip(sorted(told, key=lambda t: t[0]), ((0, 3), (3, 10), (10, 20))))
    assert [d for d, _ in progress] == sorted(d for d, _ in progress) and progress[-1] == (20, 20)
    client.close(sub)
    assert not q.batches


def test_a_replaced_result_is_told_again_and_counted_once():
    client = PoolClient(None, Evaluator())
    told = []
    sub = client.submit(Squares(6, max_units=6), "toy", parts=[2, 4], part_done=lambda k, rows: told.append(k))
    assert told == [0, 1]
    sub.batch.absorb(0, 3, squares(b"0:3", -1))  # the queue absorbs a range again with the true result
    assert told == [0, 1, 0, 1] and sub.done == 6
    assert list(sub.results["v"][:3]) == [-1, -2, -5]
    with pytest.raises(ValueError, match="does not fit"):
        sub.batch.absorb(0, 3, squares(b"0:2"))


def test_parts_must_cover_the_batch():
    client = PoolClient(None, Evaluator())
    for parts in ([3, 2], [6, 0], [7]):
        with pytest.raises(ValueError, match="add up"):
            client.submit(Squares(6), "toy", parts=parts)


def test_in_process_items_hold_at_most_max_units():
    ev = Evaluator()
    sub = PoolClient(None, ev).run(Squares(10, max_units=3), "toy")
    assert ev.items == ["0:3", "3:3", "6:3", "9:1"]
    assert sub.finished and sub.agent_steps == 100
    assert np.array_equal(sub.results["v"], np.arange(10) ** 2 + 1)


@pytest.mark.parametrize("per_genome", [False, True])
def test_ga_work_as_genomes_or_offspring_scores_what_the_kernel_scores(per_genome):
    params, trials, seed, gen, n = ModelParams(t_max=60), 2, 4, 7, 9
    rng = np.random.default_rng(1)
    parents = random_genomes(rng, 3, 0.3, 0.03)
    pop = offspring(parents, seed, gen - 1, 0.05, 0, n)
    shared = None if per_genome else {"task1": np.array([3, 9]), "task2": np.array([5, 1]),
                                      "task3": np.array([[2, 7], [8, 4]])}
    arr = (DrawnArrangements(seed, gen, 0, trials).draw(n, builtin_maze().positions) if per_genome else shared)
    want, _ = evaluate_population(pop, arr, None, params)

    client = pool_client()
    given = client.run(GAWork(n, seed, gen, trials, shared, params, genomes=pop), "ga")
    bred = client.run(GAWork(n, seed, gen, trials, shared, params, parents=parents, scale=0.05, bred_from=gen - 1),
                      "ga")
    assert np.array_equal(given.results["scores"], want) and np.array_equal(bred.results["scores"], want)
    assert len(GAWork(n, seed, gen, trials, shared, params, parents=parents, scale=0.05, bred_from=gen - 1).blobs) == 1


def test_episode_work_gives_the_kernels_outcomes_in_order():
    g = random_genomes(np.random.default_rng(2), 2, 0.3, 0.03)
    gi, left, right = np.array([0, 1, 1, 0, 1]), np.array([3, 0, 9, 0, 2]), np.array([0, 4, 0, 0, 7])
    x0 = 0.5 + np.random.default_rng(3).uniform(-0.2, 0.2, (5, 12))
    params = ModelParams(t_max=80)
    want = evaluate_episodes(g, gi, left, right, x0, None, params)
    sub = pool_client().run(EpisodeWork(EpisodesPayload(g, gi, left, right, x0, params)), "episodes")
    for k in ("judgment", "steps", "crashes", "perceived"):
        assert np.array_equal(sub.results[k], getattr(want, k)), k
    assert sub.agent_steps == want.agent_steps
