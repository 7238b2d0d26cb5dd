"""The leased work queue: every unit computed exactly once, whatever happens to workers."""
import numpy as np

from coordinator.pool import Batch, ChunkPolicy, WorkQueue


class R:
    def __init__(self, start, count, elapsed=0.01):
        self.start, self.count, self.elapsed_s, self.agent_steps = start, count, elapsed, count * 10


def make_batch(n, absorbed):
    def make(item, start, count):
        return (item, start, count)

    def absorb(start, count, res):
        absorbed.append((start, count))

    return Batch(7, n, make, absorb)


def test_units_are_handed_out_exactly_once_and_batch_finishes():
    q = WorkQueue(ChunkPolicy())
    got = []
    q.start(make_batch(1000, got))
    q.workers |= {"a", "b"}
    t = 0.0
    while not q.batch.finished:
        for w in ("a", "b"):
            it = q.request(w, t)
            if it is not None:
                item, start, count = it
                assert q.result(item, 7, R(start, count), t)
        t += 0.01
    covered = np.zeros(1000, int)
    for s, c in got:
        covered[s:s + c] += 1
    assert (covered == 1).all()
    sizes = [c for _, c in got]
    assert sizes[-1] < sizes[0]  # the end of the batch is cut finer


def test_items_of_a_dead_worker_are_requeued():
    q = WorkQueue()
    got = []
    q.start(make_batch(100, got))
    q.workers |= {"a", "b"}
    item_a = q.request("a", 0.0)
    assert q.worker_gone("a") == 1
    item_b = q.request("b", 0.1)
    assert (item_b[1], item_b[2]) == (item_a[1], item_a[2])  # the same range, a new item id
    assert item_b[0] != item_a[0]
    assert not q.result(item_a[0], 7, R(item_a[1], item_a[2]), 0.2)  # the dead lease is void
    assert q.result(item_b[0], 7, R(item_b[1], item_b[2]), 0.2)


def test_expired_leases_are_requeued_and_late_results_ignored_once_done():
    q = WorkQueue(ChunkPolicy(lease_min_s=1.0, lease_factor=0.0))
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert q.expire(0.5) == 0
    assert q.expire(2.0) == 1
    it2 = q.request("b", 2.1)
    assert q.result(it2[0], 7, R(it2[1], it2[2]), 2.2)
    assert not q.result(it[0], 7, R(it[1], it[2]), 2.3)
    assert got.count((it[1], it[2])) == 1


def test_results_from_another_batch_or_unknown_items_are_ignored():
    q = WorkQueue()
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert not q.result(it[0], 8, R(it[1], it[2]), 0.1)  # another batch (generation)
    assert not q.result(999, 7, R(0, 1), 0.1)
    assert q.stats.ignored == 2 and not got


def test_straggler_is_duplicated_and_first_result_wins():
    q = WorkQueue(ChunkPolicy(straggler_min_s=1.0))
    got = []
    q.start(make_batch(4, got))
    q.workers |= {"a", "b"}
    items = []
    while (it := q.request("a", 0.0)) is not None:
        items.append(it)
    assert q.request("b", 0.5) is None  # nothing late yet
    dup = q.request("b", 5.0)
    assert dup is not None and (dup[1], dup[2]) == (items[0][1], items[0][2])
    assert q.result(dup[0], 7, R(dup[1], dup[2]), 5.1)
    assert not q.result(items[0][0], 7, R(items[0][1], items[0][2]), 5.2)
    assert got.count((items[0][1], items[0][2])) == 1


def test_invalid_result_requeues_the_range():
    q = WorkQueue()
    got = []
    b = make_batch(10, got)
    b.check = lambda res, start, count: "bad" if res.count != count else None
    q.start(b)
    it = q.request("a", 0.0)
    assert not q.result(it[0], 7, R(it[1], it[2] + 1), 0.1)
    again = q.request("a", 0.2)
    assert (again[1], again[2]) == (it[1], it[2])


def test_a_range_failing_on_workers_is_requeued_then_given_up():
    from coordinator.pool import MAX_FAILURES

    q = WorkQueue()
    got = []
    q.start(make_batch(10, got))
    for k in range(MAX_FAILURES):
        it = q.request("a", float(k))
        assert it is not None and (it[1], it[2]) == (0, q.leases[it[0]].count)
        assert q.fail(it[0], "boom")
        assert (q.batch.error is not None) == (k == MAX_FAILURES - 1)
    assert "boom" in q.batch.error and not got
    assert not q.fail(12345, "unknown item")
