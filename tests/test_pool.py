"""The leased work queue: every unit computed exactly once, whatever happens to workers, and
only the holder of a lease can answer for it."""
import numpy as np

from common.wire.envelope import Item, Result
from coordinator.pool.queue import Batch, ChunkPolicy, WorkQueue


class Q(WorkQueue):
    """A queue whose request() returns (item, start, count) and remembers each lease's token."""

    def __init__(self, policy=None):
        super().__init__("job", policy)
        self.tokens = {}

    def request(self, worker, now):
        raw = super().request(worker, now)
        if raw is None:
            return None
        it = Item.decode(raw)
        start, count = map(int, it.body.decode().split(":"))
        self.tokens[it.item] = it.lease
        return it.item, start, count


def R(q, item, count, batch=1, elapsed=0.01, token=None, kind="ok"):
    """The result of `item` as its holder sends it (or with another token)."""
    return Result("job", item, batch, q.tokens.get(item, bytes(16)) if token is None else token, kind,
                  work=count * 10, elapsed_s=elapsed, body=str(count).encode(), error="boom" if kind == "error" else "")


def make_batch(n, absorbed):
    def body(start, count):
        return f"{start}:{count}".encode()

    def absorb(start, count, data):
        if int(data) != count:
            raise ValueError("result does not fit its item")
        absorbed.append((start, count))

    return Batch(n, "test", body, absorb)


def test_units_are_handed_out_exactly_once_and_batch_finishes():
    q = Q(ChunkPolicy())
    got = []
    q.start(make_batch(1000, got))
    q.workers |= {"a", "b"}
    t = 0.0
    while not q.batch.finished:
        for w in ("a", "b"):
            it = q.request(w, t)
            if it is not None:
                item, start, count = it
                assert q.result(R(q, item, count), t)
        t += 0.01
    covered = np.zeros(1000, int)
    for s, c in got:
        covered[s:s + c] += 1
    assert (covered == 1).all()
    sizes = [c for _, c in got]
    assert sizes[-1] < sizes[0]  # the end of the batch is cut finer


def test_items_of_a_dead_worker_are_requeued():
    q = Q()
    got = []
    q.start(make_batch(100, got))
    q.workers |= {"a", "b"}
    item_a = q.request("a", 0.0)
    assert q.worker_gone("a") == 1
    item_b = q.request("b", 0.1)
    assert (item_b[1], item_b[2]) == (item_a[1], item_a[2])  # the same range, a new item id
    assert item_b[0] != item_a[0]
    assert not q.result(R(q, item_a[0], item_a[2]), 0.2)  # the dead lease is void
    assert q.result(R(q, item_b[0], item_b[2]), 0.2)


def test_expired_leases_are_requeued_and_late_results_ignored_once_done():
    q = Q(ChunkPolicy(lease_min_s=1.0, lease_factor=0.0))
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert q.expire(0.5) == 0
    assert q.expire(2.0) == 1
    it2 = q.request("b", 2.1)
    assert q.result(R(q, it2[0], it2[2]), 2.2)
    assert not q.result(R(q, it[0], it[2]), 2.3)
    assert got.count((it[1], it[2])) == 1


def test_results_from_another_batch_or_unknown_items_are_ignored():
    q = Q()
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert not q.result(R(q, it[0], it[2], batch=2), 0.1)  # another batch (generation)
    assert not q.result(R(q, 999, 1), 0.1)
    assert q.stats.ignored == 2 and not got


def test_straggler_is_duplicated_and_first_result_wins():
    q = Q(ChunkPolicy(straggler_min_s=1.0))
    got = []
    q.start(make_batch(4, got))
    q.workers |= {"a", "b"}
    items = []
    while (it := q.request("a", 0.0)) is not None:
        items.append(it)
    assert q.request("b", 0.5) is None  # nothing late yet
    dup = q.request("b", 5.0)
    assert dup is not None and (dup[1], dup[2]) == (items[0][1], items[0][2])
    assert q.result(R(q, dup[0], dup[2]), 5.1)
    assert not q.result(R(q, items[0][0], items[0][2]), 5.2)
    assert got.count((items[0][1], items[0][2])) == 1


def test_invalid_result_requeues_the_range():
    q = Q()
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert not q.result(R(q, it[0], it[2] + 1), 0.1)
    again = q.request("a", 0.2)
    assert (again[1], again[2]) == (it[1], it[2])


def test_a_range_failing_on_workers_is_requeued_then_given_up():
    from coordinator.pool.queue import MAX_FAILURES

    q = Q()
    got = []
    q.start(make_batch(10, got))
    for k in range(MAX_FAILURES):  # the same range fails on three different workers
        it = q.request(f"w{k}", float(k))
        assert it is not None and (it[1], it[2]) == (0, q.leases[it[0]].count)
        assert q.fail(R(q, it[0], it[2], kind="error"))
        assert (q.batch.error is not None) == (k == MAX_FAILURES - 1)
    assert "boom" in q.batch.error and not got
    assert not q.fail(R(q, 12345, 1, kind="error"))


def test_a_worker_whose_items_keep_failing_is_dropped_not_the_batch():
    from coordinator.pool.queue import MAX_WORKER_ERRORS

    q = Q()
    got = []
    q.start(make_batch(100, got))
    q.workers |= {"bad", "good"}
    for k in range(MAX_WORKER_ERRORS):
        it = q.request("bad", float(k))
        assert it is not None and q.fail(R(q, it[0], it[2], kind="error"))
    assert q.request("bad", 10.0) is None and "bad" in q.dropped and q.batch.error is None
    t = 11.0
    while not q.batch.finished:
        it = q.request("good", t)
        assert q.result(R(q, it[0], it[2]), t)
        t += 0.01


def test_results_and_errors_without_the_lease_token_are_refused():
    """A client that holds no lease can neither answer for another worker's item nor make the
    batch give up by sending errors for it."""
    from coordinator.pool.queue import MAX_FAILURES

    q = Q()
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    forged = bytes(16)
    assert not q.result(R(q, it[0], it[2], token=forged), 0.1)
    for _ in range(3 * MAX_FAILURES):
        assert not q.fail(R(q, it[0], it[2], token=forged, kind="error"))
    assert q.batch.error is None and q.stats.refused == 1 + 3 * MAX_FAILURES and not got
    assert q.result(R(q, it[0], it[2]), 0.2) and got == [(it[1], it[2])]


def test_reported_compute_time_is_capped_by_the_coordinators_clock():
    """A worker claiming 1e6 s for an item cannot stretch leases or the item size."""
    q = Q()
    q.start(make_batch(1000, []))
    q.workers |= {"a"}
    it = q.request("a", 0.0)
    assert q.result(R(q, it[0], it[2], elapsed=1e6), 0.5)
    assert q.unit_s["test"] <= 0.5 / it[2] and q.stats.compute_s <= 0.5


def test_open_batches_interleave_and_each_unit_is_computed_once():
    """Runs of a study share one queue: new ranges come from the open batches in turn, so one
    batch's tail is filled by another's work, and no unit is lost or computed twice."""
    q = Q()
    got_a, got_b = [], []
    a, b = q.start(make_batch(200, got_a)), q.start(make_batch(300, got_b))
    assert (a.id, b.id) == (1, 2)
    q.workers |= {"w1", "w2"}
    owners, t = [], 0.0
    while not (a.finished and b.finished):
        for w in ("w1", "w2"):
            it = q.request(w, t)
            if it is not None:
                owners.append(q.leases[it[0]].batch.id)
                assert q.result(R(q, it[0], it[2], batch=owners[-1]), t)
        t += 0.01
    assert set(owners[:4]) == {1, 2}  # interleaved from the start
    for got, n in ((got_a, 200), (got_b, 300)):
        covered = np.zeros(n, int)
        for s, c in got:
            covered[s:s + c] += 1
        assert (covered == 1).all()
    q.close(a)
    assert list(q.batches) == [2]


def test_items_grow_with_the_pool_past_what_one_coordinator_serves():
    """With few workers an item is about target_s of work; with so many that such items would
    come faster than items_per_s, items last workers / items_per_s instead (the guided cut of
    the end of a batch still applies)."""
    policy = ChunkPolicy(target_s=0.25, items_per_s=2000.0)
    for workers, want in ((2, 0.25), (500, 0.25), (1000, 0.5), (4000, 2.0)):
        q = Q(policy)
        q.start(make_batch(20_000_000, []))  # large enough for the guided cut not to bind
        q.workers |= {f"w{k}" for k in range(workers)}
        q.unit_s["test"] = 0.001  # measured: a millisecond per unit
        assert q.target_s() == want
        item, start, count = q.request("w0", 0.0)
        assert count == round(want / 0.001)
