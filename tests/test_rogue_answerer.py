"""A rogue answering on the real job's work key (issue 20, item 4), on loopback, beside a live
run with two workers.  The rogue is up before the workers first ask and answers every work query
at once (it wins every race): with "no work" for the real job, with garbage (bytes that are no
message, error replies, envelopes that hold a random credential for the real job or an item body
of random bytes), or with bogus well-formed items that the workers can compute (of a job id it
invents and of the real job id, with leases the real job never issued).  Each run finishes within
a bound of an undisturbed run's time, with the history of an undisturbed run.

On the code before item 4, workers pinned each job to the session that answered for it first, and
a query to one job ended at the first answer: the runs stalled (no generation after the first in
minutes).  Now a worker takes one answer per session per query, keeps the credentials of each
session apart, addresses every request that carries a result (or asks for the next item of a
leased one) to the session that leased it, and honest jobs ignore requests addressed to another
session, so a rogue costs the real job at most its share of the asks."""
import json
import time

import pytest

from helpers import Procs, Rogue, assert_same_run, client_session, decoded, free_port, generation_of, job_id, reference_run

RUN = ["--name", "ra", "--seed", "31", "--population", "400", "--generations", "10"]
RUN_DIR = "ra-31"
SLOW = 3.0  # an attacked run may take this many times the undisturbed one...
SLACK_S = 20.0  # ...plus this (the 2 cores are shared with background studies)


reference = reference_run(RUN)


def _timed_run(tmp, mode: str | None, keyed: bool = False, bound: float | None = None):
    """A run with two workers (with the run's key if `keyed`) and, unless `mode` is None, a rogue
    that is up before they start, all clients of one router (so that the job and the rogue are as
    far from the workers).  Returns (seconds from the workers' start to the run's end, the rogue's
    counts, summary, the workers' logs)."""
    ps = Procs(tmp)
    rogue = c = None
    try:
        port = free_port()
        ps.start(["-m", "coordinator.router", "--listen", f"tcp/127.0.0.1:{port}"], "router")
        if mode is not None:  # the rogue's queryable is declared first (routed to first, too)
            rogue = Rogue(port, mode)
        c = ps.coordinator(tmp / "runs", *RUN, "--workers", "0", "--connect", f"tcp/127.0.0.1:{port}")
        job = job_id(port)
        if rogue is not None:
            rogue.job = job
        key = []
        if keyed:
            path, end = tmp / "runs" / RUN_DIR / "worker.key", time.monotonic() + 60
            while not (path.exists() and path.stat().st_size) and time.monotonic() < end:
                time.sleep(0.02)
            key = ["--key", str(path)]
        t0 = time.monotonic()
        w1, w2 = ps.worker(port, 1, *key), ps.worker(port, 1, *key)
        if bound is None and mode is not None:
            bound = SLOW * _timed_run.plain + SLACK_S
        code = c.wait(bound if bound is not None else 600)
        wall = time.monotonic() - t0
        assert code == 0, c.stderr()
        worker_logs = w1.stderr() + w2.stderr()
    except AssertionError as exc:
        gens = [g for g in map(generation_of, c.all_lines if c else []) if g is not None]
        raise AssertionError(f"{mode}: the run did not finish within its bound (last generation "
                             f"{max(gens, default=None)}; rogue {rogue and rogue.counts})\n{exc}") from None
    finally:
        if rogue is not None:
            rogue.close()
        ps.close()
    return wall, (rogue.counts if rogue else {}), json.loads(c.all_lines[-1])["summary"], worker_logs


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The undisturbed time of the same setup (two workers, no rogue)."""
    tmp = tmp_path_factory.mktemp("plain")
    wall, _, summary, _ = _timed_run(tmp, None)
    _timed_run.plain = wall
    return tmp / "runs" / RUN_DIR, wall


def _attacked(mode, reference, plain, tmp_path):
    wall, counts, summary, logs = _timed_run(tmp_path, mode)
    assert_same_run(reference, tmp_path / "runs" / RUN_DIR)
    assert_same_run(reference, plain[0])
    print(f"rogue answering {mode}: {wall:.1f} s against {plain[1]:.1f} s undisturbed "
          f"({wall / plain[1]:.2f} x); rogue {counts}")
    assert counts["queries"] > 0 and counts["answers"] > 0, counts  # the rogue did answer the workers
    assert summary["workers"] == 2  # both honest workers delivered
    assert "answered by 2 sessions" in logs  # each worker saw the second session and said so
    assert logs.count("answered by 2 sessions") <= 2  # once per worker and job, not per reply
    return counts


def test_a_rogue_answering_no_work_first_does_not_starve_the_run(reference, plain, tmp_path):
    """Before: the workers pinned the job to the rogue's session and never got an item (the run
    never finished)."""
    _attacked("nowork", reference, plain, tmp_path)


def test_a_rogue_answering_garbage_first_does_not_starve_the_run(reference, plain, tmp_path):
    """Before: a well-formed answer holding garbage (a random credential for the real job) pinned
    the job to the rogue or locked the worker out of its identity there."""
    _attacked("garbage", reference, plain, tmp_path)


def test_a_rogue_answering_bogus_items_costs_at_most_its_share(reference, plain, tmp_path):
    """Before: the workers computed the rogue's items and nothing of the real job.  Now they compute
    some of the rogue's (its share of the asks) and the run finishes."""
    counts = _attacked("bogus", reference, plain, tmp_path)
    assert counts["results"] > 0, counts  # the workers did compute bogus items, and sent them to the rogue


def test_a_rogue_answering_items_past_the_item_bound_costs_their_decode(reference, plain, tmp_path):
    """Issue 36's rogue: valid items of about 2 x 10^9 agent-steps each, answering first.  Before,
    a worker computed them (the run took 74 s against 8.8 s).  Now an item may ask for
    MAX_ITEM_AGENT_STEPS at most: each is refused at its decode, and the rogue gets error results
    and nothing else (`benchmarks/rogue_cost.py` times it: docs/PERFORMANCE.md)."""
    counts = _attacked("costly", reference, plain, tmp_path)
    assert counts["refused"] > 0 and counts["results"] == 0, counts


HEAVY_SLOW = 8.0  # a rogue with items as costly as allowed gets half of each worker, a second at a time


def test_a_rogue_answering_the_costliest_items_allowed_gets_its_share_of_time_not_more(reference, plain, tmp_path):
    """A rogue answering first with items as costly as an item may be (about a second of a core
    each) against a job whose items take milliseconds: the workers share their time, not their
    turns, so the rogue's items are computed, but the run still ends, with the undisturbed history
    (by turns, each worker would give the rogue 99 % of its time).  The workers wait briefly for
    the job between its generations rather than start another rogue item."""
    wall, counts, summary, _ = _timed_run(tmp_path, "heavy", bound=HEAVY_SLOW * _timed_run.plain + SLACK_S)
    assert_same_run(reference, tmp_path / "runs" / RUN_DIR)
    print(f"rogue answering heavy items: {wall:.1f} s against {plain[1]:.1f} s undisturbed "
          f"({wall / plain[1]:.2f} x); rogue {counts}")
    assert counts["results"] > 0 and summary["workers"] == 2, counts  # it had its share, and the job its workers


@pytest.mark.slow
def test_a_rogue_answering_bogus_items_gets_nothing_from_keyed_workers(reference, plain, tmp_path):
    """Issue 36: beside workers holding the run's key, the rogue of the case above (computable
    items of the real job's id and of a made-up job, answering first) gets none of their time:
    a keyed worker takes only items whose job proves the key back.  Its cost to the run is
    printed (`pytest -s -k keyed_workers`; docs/PERFORMANCE.md)."""
    (tmp_path / "alone").mkdir()
    alone, _, _, _ = _timed_run(tmp_path / "alone", None, keyed=True)
    wall, counts, summary, _ = _timed_run(tmp_path, "bogus", keyed=True)
    assert_same_run(reference, tmp_path / "runs" / RUN_DIR)
    assert_same_run(reference, tmp_path / "alone" / "runs" / RUN_DIR)
    print(f"rogue answering bogus items beside keyed workers: {wall:.1f} s against {alone:.1f} s undisturbed "
          f"({wall / alone:.2f} x; unkeyed workers undisturbed: {plain[1]:.1f} s); rogue {counts}")
    assert counts["answers"] > 0 and counts["results"] == 0, counts  # it answered; nobody computed its items
    assert summary["workers"] == 2 and summary["evaluated_in_process"] == 0  # trusted: nothing computed again


def test_a_job_leaves_requests_for_another_session_alone():
    """The job's side: a request addressed to another session on the job's key gets no answer and
    changes nothing (no identity, no item, its result not looked at), and a proof naming another
    session is not this job's."""
    import zenoh

    from common.wire.envelope import Item, NoWork, Proof, Request, Result
    from common.wire.zconfig import make_config
    from coordinator.pool.batch import Batch
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import PoolServer

    absorbed = []
    batch = Batch(8, "test", lambda start, count: f"{start}:{count}".encode(),
                  lambda start, count, body: absorbed.append((start, count)))
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"])) as session:
        server = PoolServer(session, "tmaze-test", WorkQueue("job-s", ItemPolicy(min_units=2)))
        server.queue.start(batch)
        key = "tmaze-test/job/job-s/work"

        def ask(req: Request):
            handler = session.get(key, payload=req.encode(), timeout=2, consolidation=zenoh.ConsolidationMode.NONE)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                server.poll(0.01)
            return decoded(handler)

        elsewhere = "abcdef0123456789"
        assert server.zid != elsewhere
        assert ask(Request("w", to=elsewhere)) == []  # not ours: no answer at all
        assert server.elsewhere == 1 and not server.idents and not server.queue.leases
        (a0,) = ask(Request("w-a", to=server.zid))  # ours: an identity (a first answer carries no item)
        (b0,) = ask(Request("w-b"))  # for any session: ours too
        assert isinstance(a0, NoWork) and isinstance(b0, NoWork) and a0.auth and b0.auth and len(server.idents) == 2
        assert not server.queue.leases  # nothing built for a first contact
        cred = a0.auth
        (a,) = ask(Request("w-a", auth=[Proof.make("job-s", cred, 1, server.zid)], to=server.zid))  # proved: an item
        assert isinstance(a, Item) and a.auth is None
        ok = Result("job-s", a.item, a.batch, a.lease, "ok", agent_steps=1, body=b"x")
        # its result, in a request for another session: not looked at, the lease stays out
        assert ask(Request("w-a", ok, auth=[Proof.make("job-s", cred, 2, server.zid)], to=elsewhere)) == []
        assert not absorbed and a.item in server.queue.leases and server.elsewhere == 2
        # a proof of w-a's identity that names another session is not for this job: a new identity
        n = len(server.idents)
        ask(Request("w-a", auth=[Proof.make("job-s", cred, 3, elsewhere)]))
        assert len(server.idents) == n + 1
        # w-a hands it in to this session, with its proof for it: accepted
        ask(Request("w-a", ok, auth=[Proof.make("job-s", cred, 4, server.zid)], to=server.zid))
        assert absorbed == [tuple(map(int, a.body.decode().split(":")))] and a.item not in server.queue.leases
        server.close()


def test_a_lease_is_requeued_by_its_identitys_own_token_never_by_a_name():
    """Issue 27: anyone may declare a worker token under any name (`local-1`, the name the job's
    own workers show): declared and withdrawn, it requeues nothing, nor does an identity token
    with a tag made without the identity's key.  The identity's own token (its tag a MAC under
    its key, what the worker holding it declares) requeues its leases when it goes."""
    import zenoh

    from common.wire import keys
    from common.wire.zconfig import make_config
    from coordinator.pool.batch import Batch
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import PoolServer

    port = free_port()
    events = []
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as session:
        server = PoolServer(session, "tmaze-t", WorkQueue("job-l", ItemPolicy(min_units=2),
                                                          events=lambda kind, **kw: events.append((kind, kw))))
        (mine,) = server.local_identities(1)
        name = server.idents.known[mine.cred.id].name
        b = server.queue.start(Batch(8, "test", lambda s, c: b"x", lambda s, c, body: None))
        assert server.queue.request(name, time.monotonic()) is not None
        held = set(server.queue.leases)

        def declared_then_withdrawn(key: str) -> None:
            with client_session(port) as attacker:
                token = attacker.liveliness().declare_token(key)
                time.sleep(0.3)
                token.undeclare()
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    server.poll(0.01)

        declared_then_withdrawn(keys.worker_token("tmaze-t", "local-1"))
        declared_then_withdrawn(keys.identity_token("tmaze-t", "job-l", mine.cred.id, "0" * 32))
        assert set(server.queue.leases) == held and not b.retry  # nothing requeued
        declared_then_withdrawn(keys.identity_token("tmaze-t", "job-l", mine.cred.id, mine.cred.alive_tag("job-l")))
        assert not server.queue.leases and b.retry and b.requeued == 1
        assert [kw for kind, kw in events if kind == "identity_gone"] == [{"worker": name, "requeued": 1}]
        server.close()
