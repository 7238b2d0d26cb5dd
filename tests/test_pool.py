"""The leased work queue: every unit computed exactly once, whatever happens to workers, and
only the holder of a lease can answer for it; what a worker may hold follows what it delivered;
results are checked, liars quarantined and their results computed again."""
import numpy as np
import pytest

from common.wire.envelope import Item, Result
from coordinator.pool.batch import COORDINATOR, Batch, Evaluator as BaseEvaluator
from coordinator.pool.policy import ItemPolicy
from coordinator.pool.queue import WorkQueue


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


def truth(start, count):
    """The true result of units start..start+count-1 of a test batch (a value per unit)."""
    return ",".join(str(u * u + 1) for u in range(start, start + count)).encode()


def R(q, item, count, batch=1, elapsed=0.01, token=None, kind="ok", body=None):
    """The result of `item` as its honest holder sends it (or with another token or body)."""
    lease = q.leases.get(item)
    if body is None:
        body = truth(lease.start, lease.count) if lease is not None and lease.count == count else str(count).encode()
    return Result("job", item, batch, q.tokens.get(item, bytes(16)) if token is None else token, kind,
                  agent_steps=count * 10, elapsed_s=elapsed, body=body, error="boom" if kind == "error" else "")


class Evaluator(BaseEvaluator):
    """The coordinator's own evaluation of a test batch (or an error, if `broken`)."""

    def __init__(self, broken=False):
        self.broken, self.calls = broken, 0

    def compute(self, kind, body, fetch):
        self.calls += 1
        if self.broken:
            raise RuntimeError("this range cannot be computed anywhere")
        start, count = map(int, body.decode().split(":"))
        return truth(start, count), count * 10

    def units(self, kind, body):
        return body.split(b",")


def make_batch(n, absorbed, evaluator=None, critical=None, values=None):
    def body(start, count):
        return f"{start}:{count}".encode()

    def absorb(start, count, data):
        parts = data.split(b",")
        if len(parts) != count:
            raise ValueError("result does not fit its item")
        absorbed.append((start, count))
        if values is not None:
            values[start:start + count] = [int(x) for x in parts]

    return Batch(n, "test", body, absorb, evaluator=evaluator, critical=critical)


def deliver_one(q, worker, t=0.0):
    """`worker` takes an item and delivers it honestly (it has delivered, then)."""
    it = q.request(worker, t)
    assert it is not None and q.result(R(q, it[0], it[2]), t)
    return it


def test_units_are_handed_out_exactly_once_and_batch_finishes():
    q = Q(ItemPolicy())
    got = []
    q.start(make_batch(1000, got))
    for w in ("a", "b"):
        q.trust(w)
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
    for w in ("a", "b"):
        q.trust(w)
    item_a = q.request("a", 0.0)
    assert q.worker_gone("a") == 1
    item_b = q.request("b", 0.1)
    assert (item_b[1], item_b[2]) == (item_a[1], item_a[2])  # the same range, a new item id
    assert item_b[0] != item_a[0]
    assert not q.result(R(q, item_a[0], item_a[2]), 0.2)  # the dead lease is void
    assert q.result(R(q, item_b[0], item_b[2]), 0.2)


def test_expired_leases_are_requeued_and_late_results_ignored_once_done():
    q = Q(ItemPolicy(lease_min_s=1.0, lease_factor=0.0))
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
    q = Q(ItemPolicy(straggler_min_s=1.0))
    got = []
    q.start(make_batch(40, got))
    for w in ("a", "b"):
        q.trust(w)
    deliver_one(q, "a")
    deliver_one(q, "b")
    items = []
    while (it := q.request("a", 0.0)) is not None:
        items.append(it)
    assert len(items) == q.policy.max_held  # what one worker may hold
    while (it := q.request("b", 0.1)) is not None:
        assert q.result(R(q, it[0], it[2]), 0.1)
    assert q.request("b", 0.5) is None  # nothing late yet
    dup = q.request("b", 5.0)
    assert dup is not None and (dup[1], dup[2]) == (items[0][1], items[0][2])
    assert q.result(R(q, dup[0], dup[2]), 5.1)
    assert not q.result(R(q, items[0][0], items[0][2]), 5.2)
    assert got.count((items[0][1], items[0][2])) == 1


def test_a_new_identity_holds_one_item_and_more_once_it_delivered():
    q = Q()
    q.start(make_batch(1000, []))
    first = q.request("new", 0.0)
    assert first is not None and q.request("new", 0.0) is None  # one item until it delivers
    assert q.result(R(q, first[0], first[2]), 0.1)
    held = [q.request("new", 0.2) for _ in range(10)]
    assert sum(h is not None for h in held) == q.policy.max_held


def test_expired_leases_cut_what_a_worker_may_hold_then_suspend_it():
    q = Q(ItemPolicy(lease_min_s=1.0, lease_factor=0.0, suspend_s=60.0))
    q.start(make_batch(1000, []))
    deliver_one(q, "w")
    for k in range(q.policy.max_held):
        assert q.request("w", 1.0) is not None
    assert q.expire(3.0) == q.policy.max_held  # every lease expired: max_held strikes
    assert q.peers.allowance("w", 3.0) == 0 and q.request("w", 3.0) is None  # suspended for a while
    assert q.request("w", 62.0) is None and q.peers.allowance("w", 64.0) == 1  # then one chance
    it = q.request("w", 64.0)
    assert it is not None and q.result(R(q, it[0], it[2]), 64.1)
    assert q.peers.allowance("w", 64.2) == q.policy.max_held  # a result wipes the strikes


def test_items_only_unproven_identities_hold_are_copied_at_once_for_a_worker_that_delivered():
    """Hoarders: every new identity takes one item and never answers; when nothing else is left,
    a worker that has delivered gets copies of theirs at once, and the batch finishes."""
    q = Q()
    got = []
    q.start(make_batch(200, got))
    deliver_one(q, "honest")
    k = 0
    while q.batch.next_start < 200:  # the hoarders take every fresh range
        assert q.request(f"hoarder-{k}", 0.2) is not None
        k += 1
    t = 0.3
    while not q.batch.finished:
        it = q.request("honest", t)
        assert it is not None, "the honest worker was left without work"
        assert q.result(R(q, it[0], it[2]), t)
        t += 0.001
    assert t < 1.0 + 0.3 and k >= 3  # no straggler delay: copies went out at once
    covered = np.zeros(200, int)
    for s_, c in got:
        covered[s_:s_ + c] += 1
    assert (covered == 1).all()
    assert q.request("hoarder-new", t) is None  # an unproven identity gets no copies


def test_hoarders_under_new_identities_holding_every_range_before_anyone_delivered_hold_nothing_back():
    """Issue 27, the run's first second: identities cost nothing, so hoarders asking under a new
    one each time take every range of a batch (and copies of them) before any honest worker
    asks.  An honest newcomer still gets a copy of a range only such identities hold (the fewest
    copies first: copies of identities that delivered nothing are not limited for a newcomer),
    proves itself with it, and finishes the batch on copies; no lease is waited out."""
    q = Q(ItemPolicy(min_units=4))
    got = []
    q.start(make_batch(120, got))
    k = 0
    t = 0.0
    for k in range(2000):  # fresh ranges first, then copies of them (a newcomer's are not limited)
        assert q.request(f"sybil-{k}", t) is not None
    assert q.batch.next_start == 120
    while not q.batch.finished:
        it = q.request("honest", t)
        assert it is not None, "the honest newcomer was left without work"
        assert q.result(R(q, it[0], it[2]), t)
        t += 0.001
    assert t < q.policy.lease_min_s and q.expire(t) == 0 and q.stats.requeued == 0
    covered = np.zeros(120, int)
    for s_, c in got:
        covered[s_:s_ + c] += 1
    assert (covered == 1).all()


def test_a_hoarder_whose_item_was_finished_by_a_copy_takes_no_new_one_until_its_lease_ends():
    """Issue 27: an identity that has delivered nothing and never answers holds one item per
    lease time, not one per batch: its item, copied and finished by another worker, still counts
    against it in the next batch until its result comes or its deadline passes; then it is
    struck and suspended like any holder of an expired lease.  A late answer frees it at once."""
    q = Q()
    q.start(make_batch(100, []))
    deliver_one(q, "honest")
    hoarded = q.request("hoarder", 0.2)
    quiet = q.request("slow", 0.2)  # another newcomer, one that will answer late
    assert hoarded is not None and quiet is not None
    t = 0.3
    while not q.batch.finished:
        it = q.request("honest", t)
        assert q.result(R(q, it[0], it[2]), t)
        t += 0.001
    q.close(q.batch)
    q.start(make_batch(100, []))
    assert q.request("hoarder", t) is None and q.request("slow", t) is None  # what they took still counts
    q.result(R(q, quiet[0], quiet[2], token=q.tokens[quiet[0]]), t)  # the slow one answers, late
    assert q.request("slow", t) is not None
    deadline = q.peers.owed[hoarded[0]].deadline
    assert q.request("hoarder", deadline - 0.1) is None
    q.expire(deadline + 0.1)
    assert not q.peers.owed and q.peers.of("hoarder").strikes == 1
    assert q.request("hoarder", deadline + 0.2) is None  # suspended, as after any expired lease
    assert q.request("hoarder", deadline + 0.2 + q.policy.suspend_s + 1) is not None


@pytest.mark.parametrize("evaluator", [False, True])
def test_a_new_identity_outrun_by_its_backup_copy_is_proven_by_its_equal_late_result(evaluator):
    """A far worker in short generations: it takes its one item, a proven worker gets a copy at
    once (only an unproven identity holds the range) and delivers first.  The far worker's
    late result, equal to the accepted one, still counts as delivered (before, it was dropped
    and the far worker stayed at one item, outrun every time); a different late result proves
    nothing, and with an evaluator it is settled as a second opinion (the liar quarantined)."""
    for honest in (True, False):
        q = Q(ItemPolicy(recheck=0.0, probation=0))
        ev = Evaluator() if evaluator else None
        q.start(make_batch(8, [], ev))
        deliver_one(q, "near")
        while q.batch.next_start < 8:  # the far worker's one item, then the near one takes the rest
            it = q.request("far" if "far" not in {v.worker for v in q.leases.values()} else "near", 0.1)
            if q.leases[it[0]].worker == "near":
                assert q.result(R(q, it[0], it[2]), 0.1)
        (far_item, far_lease), = [(k, v) for k, v in q.leases.items() if v.worker == "far"]
        copy = q.request("near", 0.2)  # nothing else left: a copy of the far worker's range
        assert copy is not None and q.leases[copy[0]].start == far_lease.start
        assert q.result(R(q, copy[0], copy[2]), 0.3) and q.batch.finished
        body = truth(far_lease.start, far_lease.count) if honest else b",".join([b"7"] * far_lease.count)
        late = Result("job", far_item, 1, q.tokens[far_item], "ok", agent_steps=far_lease.count * 10, elapsed_s=0.2, body=body)
        forged = Result("job", far_item, 1, bytes(16), "ok", agent_steps=far_lease.count * 10, elapsed_s=0.2, body=body)
        assert not q.result(forged, 0.35) and q.peers.of("far").delivered == 0  # a forged token proves nothing
        assert not q.result(late, 0.4)  # the range was accepted already: nothing changes
        assert q.peers.of("far").delivered == (1 if honest or evaluator else 0)  # (a second opinion counts)
        assert q.peers.allowance("far", 0.5) == (4 if honest else (0 if evaluator else 1))
        assert ("far" in q.peers.liars) == (evaluator and not honest)
        assert q.batch.accepted[far_lease.start].body == truth(far_lease.start, far_lease.count)


def test_invalid_result_requeues_the_range():
    q = Q()
    got = []
    q.start(make_batch(10, got))
    it = q.request("a", 0.0)
    assert not q.result(R(q, it[0], it[2] + 1), 0.1)
    again = q.request("a", 0.2)
    assert (again[1], again[2]) == (it[1], it[2])


def test_a_range_failing_on_workers_is_requeued_then_given_up():
    from coordinator.pool.results import MAX_FAILURES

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
    from coordinator.pool.results import MAX_WORKER_ERRORS

    q = Q()
    got = []
    q.start(make_batch(100, got))
    q.workers |= {"bad", "good"}
    for k in range(MAX_WORKER_ERRORS):
        it = q.request("bad", float(k))
        assert it is not None and q.fail(R(q, it[0], it[2], kind="error"))
    assert q.request("bad", 10.0) is None and "bad" in q.peers.dropped and q.batch.error is None
    t = 11.0
    while not q.batch.finished:
        it = q.request("good", t)
        assert q.result(R(q, it[0], it[2]), t)
        t += 0.01


def test_results_and_errors_without_the_lease_token_are_refused():
    """A client that holds no lease can neither answer for another worker's item nor make the
    batch give up by sending errors for it."""
    from coordinator.pool.results import MAX_FAILURES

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
    assert q.sizer.unit_s["test"] <= 0.5 / it[2] and q.stats.compute_s <= 0.5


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
    policy = ItemPolicy(target_s=0.25, items_per_s=2000.0)
    for workers, want in ((2, 0.25), (500, 0.25), (1000, 0.5), (4000, 2.0)):
        q = Q(policy)
        q.start(make_batch(20_000_000, []))  # large enough for the guided cut not to bind
        for k in range(workers):
            q.trust(f"w{k}")
        q.sizer.unit_s["test"] = 0.001  # measured: a millisecond per unit
        assert q.sizer.target_s() == want
        item, start, count = q.request("w0", 0.0)
        assert count == round(want / 0.001)


def test_an_item_for_a_worker_that_delivered_holds_at_least_tail_s_and_leaves_no_smaller_tail():
    """Issue 35: once the unit time is measured, a worker that has delivered gets no item of
    less than tail_s of work, and the whole rest of its batch when less than that would be
    left; an identity that has delivered nothing keeps its small newcomer's share."""
    policy = ItemPolicy(tail_s=0.004)
    q = Q(policy)
    q.start(make_batch(1000, []))
    for w in ("a", "b"):
        q.trust(w)
    q.sizer.unit_s["test"] = 0.0001  # 0.1 ms a unit: tail_s is 40 units
    first = deliver_one(q, "a")[2]
    counts, rest = [], 1000 - first
    while rest:
        item, _, count = q.request("a", 0.0)
        assert q.result(R(q, item, count), 0.0)
        counts.append(count)
        rest -= count
    assert min(counts) >= 40 and sum(counts) == 1000 - first
    assert counts[-1] >= 40  # the last item took the rest rather than leave less than 40 behind
    q2 = Q(policy)
    q2.start(make_batch(1000, []))
    q2.sizer.unit_s["test"] = 0.0001
    _, _, first = q2.request("newcomer", 0.0)
    assert first < 40  # a newcomer's share is not raised to the floor


def test_a_range_reported_failed_is_computed_by_the_coordinator_and_the_reporters_quarantined():
    """A lease holder rotating its identity cannot make a batch give up: after MAX_FAILURES
    reports the coordinator computes the range itself, and every reporter is a liar."""
    from coordinator.pool.results import MAX_FAILURES

    q = Q()
    got, ev = [], Evaluator()
    q.start(make_batch(10, got, ev))
    for k in range(MAX_FAILURES):
        it = q.request(f"sybil-{k}", float(k))
        assert it is not None and it[1] == 0 and q.fail(R(q, it[0], it[2], kind="error"))
    assert q.batch.error is None and ev.calls == 1 and q.batch.done[:it[2]].all()
    assert set(q.peers.liars) == {f"sybil-{k}" for k in range(MAX_FAILURES)}
    assert q.request("sybil-0", 5.0) is None  # quarantined


def test_a_range_the_coordinator_cannot_compute_either_gives_the_batch_up_with_its_error():
    from coordinator.pool.results import MAX_FAILURES

    q = Q()
    q.start(make_batch(10, [], Evaluator(broken=True)))
    for k in range(MAX_FAILURES):
        it = q.request(f"w{k}", float(k))
        q.fail(R(q, it[0], it[2], kind="error"))
    assert "cannot be computed by the coordinator either" in q.batch.error
    assert "this range cannot be computed anywhere" in q.batch.error and not q.peers.liars


def _drive(q, workers, liar=None, lie=lambda body: body, t0=0.0, steps=100_000, checks_only=False):
    """Serve the open batch with `workers` in turn until it is finished; `liar` alters its bodies
    (only its second opinions on others' results, with `checks_only`)."""
    t = t0
    for _ in range(steps):
        if q.batch.finished:
            return t
        for w in workers:
            it = q.request(w, t)
            if it is not None:
                res = R(q, it[0], it[2])
                if w == liar and (q.leases[it[0]].check or not checks_only):
                    res.body = lie(res.body)
                q.result(res, t)
        q.settle(t)
        t += 0.01
    raise AssertionError("the batch did not finish")


@pytest.mark.parametrize("mode", ["max", "zero", "off-by-one-on-one-range"])
def test_a_liar_is_caught_by_second_opinions_and_its_results_computed_again(mode):
    n = 300
    values = np.zeros(n, np.int64)
    ev = Evaluator()
    q = Q(ItemPolicy(recheck=0.0, probation=2))
    q.start(make_batch(n, [], ev, values=values))
    lied = []

    def lie(body):
        parts = body.split(b",")
        lied.append(1)
        if mode == "max":
            return b",".join([b"999999"] * len(parts))
        if mode == "zero":
            return b",".join([b"0"] * len(parts))
        return b",".join([str(int(parts[0]) + 1).encode()] + parts[1:]) if len(lied) == 1 else body

    _drive(q, ["h1", "liar", "h2"], liar="liar", lie=lie)
    assert list(q.peers.liars) == ["liar"]
    assert (values == [u * u + 1 for u in range(n)]).all()  # every unit true at the end
    assert q.batch.agent_steps == sum(c * 10 for c in (a.count for a in q.batch.accepted.values()))


def test_a_liar_on_a_critical_unit_is_caught_by_the_coordinator():
    """No second opinions at all (recheck 0, no probation): the critical units (a generation's
    elites) are still computed by the coordinator, so an inflated one cannot become a parent."""
    n = 100
    values = np.zeros(n, np.int64)
    ev = Evaluator()
    q = Q(ItemPolicy(recheck=0.0, probation=0))
    q.start(make_batch(n, [], ev, critical=lambda: np.argsort(-values, kind="stable")[:5], values=values))
    _drive(q, ["h", "liar"], liar="liar", lie=lambda body: b",".join([b"10000000"] * len(body.split(b","))))
    assert list(q.peers.liars) == ["liar"] and (values == [u * u + 1 for u in range(n)]).all()
    assert q.stats.evaluated >= 5


def test_the_workers_the_job_started_itself_are_not_checked_and_the_others_still_are():
    """A trusted worker (one the job started and gave its identity at its start): none of its
    results is computed again, neither in probation nor as a critical unit; the untrusted worker
    beside it is checked as before: its first results by another worker, its critical units by
    the coordinator."""
    n = 400
    values = np.zeros(n, np.int64)
    ev = Evaluator()
    q = Q(ItemPolicy(recheck=0.0, probation=2, min_units=4))
    q.trust("local")
    every = np.arange(0, n, 7)  # critical units in both workers' ranges
    q.start(make_batch(n, [], ev, critical=lambda: every, values=values))
    _drive(q, ["local", "far"])
    b = q.batch
    assert b.finished and (values == [u * u + 1 for u in range(n)]).all()
    by = {s: a for s, a in b.accepted.items()}
    mine = [s for s, a in by.items() if a.worker == "local"]
    theirs = sorted(s for s, a in by.items() if a.worker == "far")
    assert len(mine) > 2 and len(theirs) > 2
    assert all(by[s].confirmed is None for s in mine)  # never computed twice
    assert sum(by[s].confirmed == "local" for s in theirs) == 2  # far's probation, checked by local
    far_critical = {b.range_of(int(u)) for u in every if by[b.range_of(int(u))].worker == "far"
                    and by[b.range_of(int(u))].confirmed is None}
    local_critical = [u for u in every if by[b.range_of(int(u))].worker == "local"]
    assert local_critical and far_critical
    # the coordinator computed far's unconfirmed critical units, one each, and none of local's
    assert q.stats.evaluated == sum(1 for u in every if b.range_of(int(u)) in far_critical)


def test_a_fraction_of_ranges_is_checked_by_a_keyed_hash_of_the_range():
    q = Q(ItemPolicy(recheck=0.1, probation=0, min_units=1))
    b = q.start(make_batch(4000, [], Evaluator()))
    chosen = sum(q.checks.chosen(b, s, 1) for s in range(4000))
    assert 300 < chosen < 500
    assert [q.checks.chosen(b, s, 1) for s in range(50)] == [q.checks.chosen(b, s, 1) for s in range(50)]  # no clock, no worker


def test_an_honest_pool_keeps_every_result_and_confirms_the_checked_ones():
    """Issue 27: only the job itself confirms a result.  Beside a trusted worker ("a"), two
    others each have every result of their probation and some after it confirmed by "a" (a
    second opinion) or by the coordinator, never by each other; what nothing confirmed is named
    in the closed batch's `unverified`."""
    n = 500
    values = np.zeros(n, np.int64)
    q = Q(ItemPolicy(recheck=0.2, probation=3, min_units=4))
    q.trust("a")
    b = q.start(make_batch(n, [], Evaluator(), values=values))
    _drive(q, ["a", "b", "c"])
    assert not q.peers.liars and q.stats.mismatches == 0 and q.stats.confirmed > 0
    assert (values == [u * u + 1 for u in range(n)]).all()
    by = b.accepted.values()
    assert all(a.confirmed in (None, COORDINATOR, "a") for a in by)
    for w in ("b", "c"):
        mine = [a for s, a in sorted(b.accepted.items()) if a.worker == w]
        assert len(mine) > 3 and all(a.confirmed is not None for a in mine[:3])  # its probation
        assert q.peers.earned(w)
    q.close(b)
    left = {w: [s for s, a in sorted(b.accepted.items()) if a.worker == w and a.confirmed is None] for w in "bc"}
    assert {w: [s for s, _ in r] for w, r in b.unverified.items()} == {w: v for w, v in left.items() if v}
    assert "a" not in b.unverified


def test_untrusted_identities_never_give_a_second_opinion():
    """Issue 27: two identities that agree prove nothing (one attacker may hold thousands), so
    no check lease ever goes to an identity the job did not start: without a trusted worker the
    coordinator verifies every result of the probation itself."""
    n = 300
    values = np.zeros(n, np.int64)
    q = Q(ItemPolicy(recheck=0.5, probation=1000, min_units=4))
    b = q.start(make_batch(n, [], Evaluator(), values=values))
    checks = []
    t = 0.0
    while not b.finished:
        for w in ("x", "y", "z"):
            it = q.request(w, t)
            if it is not None:
                checks.append(q.leases[it[0]].check)
                q.result(R(q, it[0], it[2]), t)
        q.settle(t)
        t += 0.01
    assert checks and not any(checks)
    assert all(a.confirmed == COORDINATOR for a in b.accepted.values())  # all of it, by the job itself
    assert q.stats.evaluated == len(b.accepted)


def test_a_trusted_worker_giving_false_second_opinions_is_caught_and_the_batch_finishes():
    """A worker the job started but whose second opinions are false (a faulty machine): the
    coordinator settles each difference, quarantines it, and the batch finishes true."""
    n = 300
    values = np.zeros(n, np.int64)
    q = Q(ItemPolicy(recheck=0.5, probation=2))
    q.trust("liar")
    q.start(make_batch(n, [], Evaluator(), values=values))
    _drive(q, ["h1", "liar", "h2"], liar="liar", lie=lambda body: b",".join([b"0"] * len(body.split(b","))),
           checks_only=True)
    assert list(q.peers.liars) == ["liar"] and not q.batch.checking
    assert (values == [u * u + 1 for u in range(n)]).all()


def test_a_first_start_says_its_local_workers_are_starting_not_that_none_is_connected(caplog):
    """While the job's own workers compile the kernel (about half a minute on a fresh machine), the
    warning names them and says why, once (the wait warns every 30 s); with no local workers it
    asks for `worker --connect` as before."""
    import logging
    import time

    import zenoh

    from common.wire.zconfig import make_config
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import PoolServer
    from helpers import free_port

    cfg = make_config(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"])
    with zenoh.open(cfg) as session:
        for local, words in ((1, "the local worker is starting"), (2, "the local workers (2) are starting"),
                             (0, "no worker connected")):
            server = PoolServer(session, "tmaze-test", WorkQueue(f"job-{local}", ItemPolicy()))
            server.started_local(local)
            caplog.clear()
            t_end = time.monotonic() + 0.4
            with caplog.at_level(logging.WARNING):
                server.wait(lambda: time.monotonic() > t_end, no_worker_warn_s=0.1)
            server.close()
            said = [r.getMessage() for r in caplog.records if words in r.getMessage()]
            assert said, [r.getMessage() for r in caplog.records]
            if local:
                assert len(said) == 1 and "numba compiles the kernel once" in said[0]


def test_a_flood_of_quarantines_writes_a_bounded_number_of_lines():
    """Issue 27: identities cost an attacker nothing, so one that lies under hundreds of them
    must not make the job write hundreds of lines: a quarantine is logged and written at most
    once a second, with the count it stands for; every liar is still refused."""
    from coordinator.pool.results import LIAR_EVERY_S

    events = []
    q = WorkQueue("job", events=lambda kind, **kw: events.append((kind, kw)))
    for k in range(500):
        q.quarantine(f"sybil-{k}", "made up")
    assert len(q.peers.liars) == 500
    liar = [kw for kind, kw in events if kind == "liar"]
    assert liar == [{"worker": "sybil-0", "reason": "made up", "count": 1}]  # the rest held back...
    q.results.limit.last["liar"] -= LIAR_EVERY_S  # ...until a second has passed
    q.quarantine("sybil-500", "made up")
    assert [kw["count"] for kind, kw in events if kind == "liar"] == [1, 500]


def test_item_sizes_count_the_workers_that_delivered_not_names_anyone_can_declare():
    """Issue 36: 200 liveliness tokens (names anyone may declare) leave every item's size as it
    is without them, and so do 200 identities that took an item and never delivered; the job's
    trusted identities count from the start, and one that delivers counts."""
    def sizes(fakes: int) -> list[int]:
        q = Q(ItemPolicy(recheck=0.0))
        q.start(make_batch(10_000_000, []))
        q.trust("own")
        for k in range(fakes):
            q.alive(f"tmaze-worker-{k}", True)
        out = []
        for t in range(5):
            it = q.request("own", float(t))
            assert q.result(R(q, it[0], it[2]), float(t) + 0.5)
            out.append(it[2])
        return out

    assert sizes(200) == sizes(0)
    q = Q(ItemPolicy())
    assert q.pool_size() == 1
    q.trust("own-1")
    q.trust("own-2")
    assert q.pool_size() == 2
    q.start(make_batch(10_000, []))
    for k in range(200):
        assert q.request(f"newcomer-{k}", 0.0) is not None  # takes an item and never answers
    assert q.pool_size() == 2
    deliver_one(q, "stranger")
    assert q.pool_size() == 3


def test_an_honest_workers_late_copy_catches_the_false_result_that_outran_it():
    """Issue 36: two proven workers past their probation (nothing rechecked); a straggler's
    range is copied for the other; the straggler answers first, falsely.  The honest copy,
    late, is compared with the result that outran it, not dropped: the coordinator settles the
    difference, the liar is quarantined and the range holds the truth."""
    q = Q(ItemPolicy(recheck=0.0, probation=0, min_units=1))
    ev = Evaluator()
    q.start(make_batch(6, [], ev))
    deliver_one(q, "honest")
    deliver_one(q, "liar")
    while q.batch.next_start < 6:  # the liar's last range stays out; the honest worker takes the rest
        it = q.request("liar" if not any(v.worker == "liar" for v in q.leases.values()) else "honest", 0.1)
        if q.leases[it[0]].worker == "honest":
            assert q.result(R(q, it[0], it[2]), 0.1)
    (slow, held), = [(k, v) for k, v in q.leases.items() if v.worker == "liar"]
    copy = q.request("honest", 5.0)  # out far longer than usual: a straggler's copy
    assert copy is not None and q.leases[copy[0]].start == held.start
    false = b",".join([b"7"] * held.count)
    assert q.result(R(q, slow, held.count, body=false), 5.1)  # the liar first: accepted
    assert "liar" not in q.peers.liars and q.batch.accepted[held.start].body == false
    assert not q.result(R(q, copy[0], copy[2], body=truth(held.start, held.count)), 5.2)  # late: settles it
    assert "liar" in q.peers.liars and q.stats.mismatches == 1
    assert q.batch.accepted[held.start].body == truth(held.start, held.count)


def test_a_poll_that_computed_checks_returns_without_waiting_for_a_query():
    """When the coordinator's own checks finish a batch inside `poll` (a generation of workers
    started by hand: its elites, its probation results), `poll` looks at its queries without
    waiting for one, so that its owner sees the batch finished at once.  Before, it then waited
    its whole timeout for a query that every worker, parked in a long poll, would not send: about
    45 ms of every such generation."""
    import queue as queue_mod

    import zenoh

    from common.wire.zconfig import free_port, make_config
    from coordinator.pool.server import PoolServer

    class Inbox:
        def __init__(self):
            self.calls = []

        def get(self, timeout=None):
            self.calls.append(("get", timeout))
            raise queue_mod.Empty

        def get_nowait(self):
            self.calls.append(("get_nowait", None))
            raise queue_mod.Empty

    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"])) as session:
        server = PoolServer(session, "tmaze-t", WorkQueue("job-p", ItemPolicy(min_units=2)))
        try:
            real, server.inbox = server.inbox, Inbox()
            for computed, wanted in ((False, ("get", 5.0)), (True, ("get_nowait", None))):
                server.queue.settle = lambda now, c=computed: c
                server.poll(timeout=5.0)
                assert server.inbox.calls[-1] == wanted
        finally:
            server.inbox = real
            server.close()
