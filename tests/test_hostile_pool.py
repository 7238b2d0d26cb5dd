"""Hostile pool clients against a live run, on loopback (issue 20): a lease holder rotating its
identity to make a range "fail on 3 workers", requests under an honest worker's name and forged
proofs of its identity, 40 hoarders beside 2 honest workers, a flood of malformed requests, and
scores the score rule does not allow.  Each run ends with the history of an undisturbed one."""
import json
import time

import numpy as np
import pytest

from helpers import (assert_same_run, attacking, client_session, decoded, flood, free_port, generation_of,
                     reference_run, work_answers)
from worker.loop import Credentials

RUN = ["--name", "hp", "--seed", "23", "--population", "120", "--generations", "12"]


reference = reference_run(RUN)


def _items(replies):
    from common.wire.envelope import Item

    return decoded(replies, Item)


def _status_rows(s):
    from common.wire.status import JobStatus

    rows = []
    for r in s.get("tmaze/job/*/status", timeout=2):
        if r.ok is not None:
            try:
                rows += JobStatus.decode(r.ok.payload.to_bytes()).workers
            except Exception:
                pass
    return rows


def _liar_events(run_dir):
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    return [e for e in events if e.get("event") == "liar"]


def _sybil_and_impersonator(port, stop, counts):
    """Takes items and reports an error for each, under a new identity every time and under the
    names of the honest workers it reads from the status; forges proofs of their identities."""
    from common.wire.envelope import Proof, Request, Result

    rng = np.random.default_rng(1)
    with client_session(port) as s:
        while not stop.is_set():
            rows = _status_rows(s)
            names = [r.id.rsplit("#", 1)[0] for r in rows] + [f"sybil-{counts['asked']}"]
            for row in rows:  # "I am this honest worker": a proof with its number, without its key
                job_num = int(row.id.rsplit("#", 1)[1])
                for job in list(counts["jobs"]):
                    forged = Proof(job, job_num, 10**12, bytes(rng.integers(0, 256, 16, dtype=np.uint8)))
                    list(s.get(f"tmaze/job/{job}/work", payload=Request(row.id, auth=[forged]).encode(), timeout=1))
                    counts["forged_proofs"] += 1
            for name in names:
                counts["asked"] += 1
                creds = Credentials()  # a new identity for every name, every time
                todo = [m for m in work_answers(s, name, creds) if type(m).__name__ == "Item"]
                while todo and not stop.is_set():  # each error's reply brings the range back: error it again
                    it = todo.pop()
                    counts["jobs"].add(it.job)
                    err = Result(it.job, it.item, it.batch, it.lease, "error", error="RuntimeError: made up")
                    todo += [m for m in work_answers(s, name, creds, err, f"tmaze/job/{it.job}/work", 1)
                             if type(m).__name__ == "Item"]
                    counts["errors"] += 1
            time.sleep(0.02)


def test_errors_from_rotating_and_borrowed_identities_neither_stop_the_run_nor_drop_honest_workers(
        reference, procs, tmp_path):
    """Today: "one range failed on 3 different workers", exit 2 in about 2 s, and honest workers
    dropped for errors sent under their names.  Now: the coordinator computes the range itself,
    the reporters are quarantined, and proofs without the key are refused."""
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    counts = {"asked": 0, "errors": 0, "forged_proofs": 0, "jobs": set()}
    with attacking(_sybil_and_impersonator, port, counts):
        assert c.wait(300) == 0, c.stderr()
    run_dir = tmp_path / "runs" / "hp-23"
    assert_same_run(reference, run_dir)
    summary = json.loads(c.all_lines[-1])["summary"]
    assert counts["errors"] >= 3 and counts["forged_proofs"] > 0, counts
    assert summary["workers"] == 2  # both honest workers delivered to the end; no attacker did
    assert summary["liars"] and summary["evaluated_in_process"] > 0 and summary["bad_messages"] > 0
    assert _liar_events(run_dir)
    assert "Traceback" not in c.stderr()


def _hoarders(port, stop, counts, n=40):
    """`n` fake workers that take items and never answer, each asking again under a new identity
    (and under its old one, with its proof) as fast as it is answered.  (A job's first answer to
    an identity is the identity, no item: the asks under new identities take nothing.)"""
    from common.wire.envelope import Request

    creds = [Credentials() for _ in range(n)]  # each hoarder keeps its identity as a worker does
    with client_session(port) as s:
        while not stop.is_set():
            for k in range(n):
                fresh = counts["asked"] % 2 == 0  # every other ask: a brand-new identity
                counts["asked"] += 1
                replies = s.get("tmaze/job/*/work", payload=Request(f"hoarder-{k}", wait=False,
                                                                    auth=[] if fresh else creds[k].proofs()).encode(),
                                 timeout=2)
                for msg in decoded(replies):
                    if msg.auth is not None and not fresh:
                        creds[k].learn(msg.job, None, msg.auth)
                    counts["held"] += type(msg).__name__ == "Item"
            counts["rows"] = max(counts["rows"], len(_status_rows(s)))
            time.sleep(0.05)


RUN_HOARD = ["--name", "hh", "--seed", "24", "--population", "300", "--generations", "30"]
reference_hoard = reference_run(RUN_HOARD, "reference_hoard")


@pytest.mark.slow
def test_forty_hoarders_beside_two_honest_workers_hold_nothing_anyone_waits_for(reference_hoard, procs, tmp_path):
    """Hoarders take items and never answer, every other ask under a new identity.  An identity
    that has delivered nothing gets a copy of a range a worker that delivered holds, so nobody
    waits for it; the item it took and never answered counts against it until the lease's
    deadline.  No lease of the run is waited out, the history is an undisturbed run's, and the
    status lists only workers that delivered.  (The time it costs is a benchmark's:
    benchmarks/hoarders.py.)"""
    port = free_port()
    out = tmp_path / "runs"
    c = procs.coordinator(out, *RUN_HOARD, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    procs.worker(port)
    counts = {"asked": 0, "held": 0, "rows": 0}
    with attacking(_hoarders, port, counts):
        c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
        assert c.wait(600) == 0, c.stderr()
    assert_same_run(reference_hoard, out / "hh-24")
    summary = json.loads(c.all_lines[-1])["summary"]
    events = [json.loads(line) for line in (out / "hh-24" / "events.jsonl").read_text().splitlines()]
    print(f"40 hoarders: {counts['held']} items taken by them in {counts['asked']} asks; "
          f"{summary['duplicates']} copies")
    assert counts["held"] >= 20, counts  # the hoarders that keep their identity did hold items
    assert not [e for e in events if e["event"] == "lease_expired"]  # none was waited out
    assert summary["workers"] == 2 and counts["rows"] <= 2  # the status lists who delivered only


def test_a_flood_of_bad_requests_is_written_to_the_events_at_a_bounded_rate(reference, procs, tmp_path):
    """Today: 3,274 malformed requests/s wrote 65,441 lines to events.jsonl in 20 s.  Now: at
    most one bad_message event per second, each with the number it stands for."""
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    sent = 0
    t0 = time.monotonic()
    with client_session(port) as s:
        while c.p.poll() is None and time.monotonic() - t0 < 8:
            for _ in range(50):
                s.get("tmaze/job/*/work", payload=b"\x93garbage", timeout=1)
                sent += 1
            time.sleep(0.005)
        span = time.monotonic() - t0
    assert c.wait(300) == 0, c.stderr()
    assert_same_run(reference, tmp_path / "runs" / "hp-23")
    events = [json.loads(line) for line in (tmp_path / "runs" / "hp-23" / "events.jsonl").read_text().splitlines()]
    bad = [e for e in events if e.get("event") == "bad_message"]
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["bad_messages"] > 200, summary
    assert len(bad) <= span + 3, len(bad)  # one a second, not one a request
    assert sum(e.get("count", 1) for e in bad) <= summary["bad_messages"]


def test_scores_the_score_rule_does_not_allow_are_refused_at_decode():
    """49,800 where the maximum is 4,500 was accepted without a warning."""
    from common.model.params import ModelParams
    from common.wire.codec import ProtocolError
    from common.wire.tmaze import GAScores, score_bounds

    p = ModelParams()
    lo, hi = score_bounds(p, 10)
    assert int(hi.sum()) == 3 * 10 * (p.perceive_points + p.goal_points) == 4500
    assert int(lo[0]) == 10 * p.crash_points * p.t_max
    ok = np.array([[1500, 1500, 1500, 4500], [int(lo[0]), 0, 0, int(lo[0])]], np.int64)
    assert (GAScores.decode(GAScores(ok).encode(), (lo, hi)).scores == ok).all()
    for row in ([16600, 16600, 16600, 49800], [int(lo[0]) - 5, 0, 0, int(lo[0]) - 5]):
        with pytest.raises(ProtocolError, match="what the score rule allows"):
            GAScores.decode(GAScores(np.array([row], np.int64)).encode(), (lo, hi))


def _units(item) -> int:
    """Units (genomes) an item of a GA run holds."""
    from common.wire.tmaze import PAYLOADS

    payload = PAYLOADS[item.kind].decode(item.body)
    return payload.n if item.kind == "ga-offspring" else len(payload.genomes)


def _first_hoarders(port, stop, counts, n=5):
    """`n` identities that ask from the run's first second and never answer: they keep their
    credentials (so each holds what a newcomer may) and record every item's size."""
    from common.wire.envelope import Item, Request

    creds = [Credentials() for _ in range(n)]  # each hoarder keeps its identity as a worker does
    with client_session(port) as s:
        while not stop.is_set():
            for k in range(n):
                counts["asked"] += 1
                ask = Request(f"early-{k}", wait=False, auth=creds[k].proofs()).encode()
                for msg in decoded(s.get("tmaze/job/*/work", payload=ask, timeout=2)):
                    if msg.auth is not None:
                        creds[k].learn(msg.job, None, msg.auth)
                    if isinstance(msg, Item):
                        counts["units"].append(_units(msg))
            time.sleep(0.05)


def test_hoarders_present_before_any_honest_worker_hold_little_and_no_lease_is_waited_out(
        reference, procs, tmp_path):
    """Issue 27: five identities take items from the run's first second, before any honest worker
    exists, and never answer.  An identity that has delivered nothing gets at most remaining /
    (2 x 32) units (here 4, the least an item holds, of the first generation's 120), so the hoarders
    hold little; the honest workers, proven by their first small items, copy what the hoarders
    hold: no lease of the run expires (a generation that waited for one would wait 30 s), and the
    history is an undisturbed run's."""
    from coordinator.pool.policy import ItemPolicy

    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    counts = {"asked": 0, "units": []}
    with attacking(_first_hoarders, port, counts):
        end = time.monotonic() + 60
        while len(counts["units"]) < 5 and time.monotonic() < end:  # every hoarder holds an item
            time.sleep(0.1)
        assert len(counts["units"]) >= 5, counts
        procs.worker(port)
        procs.worker(port)
        assert c.wait(300) == 0, c.stderr()
    assert_same_run(reference, tmp_path / "runs" / "hp-23")
    first_cap = -(-120 // (2 * ItemPolicy().new_share))
    assert max(counts["units"]) <= max(ItemPolicy().min_units, first_cap), counts["units"]
    events = [json.loads(line) for line in (tmp_path / "runs" / "hp-23" / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e["event"] == "lease_expired"]
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["workers"] == 2 and summary["duplicates"] > 0  # the hoarders' items were copied


@pytest.mark.slow
def test_hoarders_present_at_a_resume_before_any_honest_worker_hold_nothing_back(reference, procs, tmp_path):
    """Issue 27: a run stopped after 5 generations is resumed with 40 hoarders (every other ask
    under a new identity, which takes nothing) asking before any honest worker exists.  They take
    ranges of the resumed generation and copies of them; the honest workers, newcomers too, copy
    those, prove themselves and finish: no lease is waited out, and the history is an undisturbed
    run's."""
    first = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "1", "--stop-after", "5")
    assert first.wait(300) == 0, first.stderr()
    run_dir = tmp_path / "runs" / "hp-23"
    port = free_port()
    c = procs.start(["-m", "coordinator", "run", "--resume", str(run_dir), "--quiet", "--jsonl", "--workers", "0",
                     "--listen", f"tcp/127.0.0.1:{port}"], "resumed")
    counts = {"asked": 0, "held": 0, "rows": 0}
    with attacking(_hoarders, port, counts):
        end = time.monotonic() + 60
        while counts["held"] < 20 and time.monotonic() < end:  # the hoarders hold items first (the 20
            time.sleep(0.1)  # that keep their identity: one under a new identity takes nothing)
        assert counts["held"] >= 20, counts
        procs.worker(port)
        procs.worker(port)
        assert c.wait(300) == 0, c.stderr()
    assert_same_run(reference, run_dir)
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert [e["generation"] for e in events if e["event"] == "resumed"] == [6]
    assert not [e for e in events if e["event"] == "lease_expired"]


@pytest.mark.slow
@pytest.mark.parametrize("at", ["start", "resume"])
def test_a_flood_of_fresh_identities_before_any_honest_worker_gets_nothing_and_changes_nothing(
        reference, procs, tmp_path, at):
    """Issue 36: 40 clients asking without pause and without proofs (every ask a new identity),
    from the run's first second or at a resume, before any honest worker: a job's first answer
    to an identity is the identity and nothing more, so the flood is given no item, the job builds
    none for it (nothing to copy, nothing to hand out again), and the history is an undisturbed
    run's.  (The time it costs is a benchmark's: benchmarks/flood.py.)"""
    run_dir = tmp_path / "runs" / "hp-23"
    if at == "resume":
        first = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "1", "--stop-after", "5")
        assert first.wait(300) == 0, first.stderr()
    port = free_port()
    how = ["--resume", str(run_dir)] if at == "resume" else ["--out", str(tmp_path / "runs"), *RUN]
    c = procs.start(["-m", "coordinator", "run", *how, "--quiet", "--jsonl", "--workers", "0",
                     "--listen", f"tcp/127.0.0.1:{port}"], "flooded")
    counts = {}
    with attacking(lambda p, stop, n: flood(p, 40, stop, n), port, counts):
        end = time.monotonic() + 60
        while counts.get("answers", 0) < 200 and time.monotonic() < end:  # the flood is in first
            assert c.p.poll() is None, c.stderr()
            time.sleep(0.05)
        assert counts.get("answers", 0) >= 200, counts
        procs.worker(port)
        procs.worker(port)
        assert c.wait(300) == 0, c.stderr()
    assert_same_run(reference, run_dir)
    summary = json.loads(c.all_lines[-1])["summary"]
    print(f"flood at {at}: {counts}; identities {summary['identities']}, items {summary['items']}, "
          f"coordinator CPU {summary['coordinator_cpu_s']} s")
    assert counts["items"] == 0 and counts["asks"] >= 200, counts
    assert summary["workers"] == 2


def test_first_contacts_past_the_rate_are_held_then_told_to_ask_again_and_make_no_identity():
    """Issue 36: past its rate, a first contact (a request proving no identity of the job) is held
    for a while and answered "ask again" without an identity; a request that proves one always
    goes through; closing the job answers every held one."""
    import zenoh

    from common.wire.envelope import Credential, Item, NoWork, Proof, Request
    from common.wire.zconfig import make_config
    from coordinator.pool.batch import Batch
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import Newcomers, PoolServer

    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"])) as session:
        server = PoolServer(session, "tmaze-test", WorkQueue("job-n", ItemPolicy(min_units=2)))
        server.newcomers = Newcomers("job-n", rate=0.0, burst=5.0, hold_s=3600.0)  # five at once, then none
        server.queue.start(Batch(100, "test", lambda s, c: b"x", lambda s, c, body: None))
        key = "tmaze-test/job/job-n/work"
        handlers = [session.get(key, payload=Request(f"new-{k}").encode(), timeout=30) for k in range(20)]
        end = time.monotonic() + 10
        while len(server.newcomers.held) + len(server.idents) < 20 and time.monotonic() < end:
            server.poll(0.01)
        assert len(server.idents) == 5 and len(server.newcomers.held) == 15  # identities for five only
        ident = next(iter(server.idents.known.values()))
        proof = Proof.make("job-n", Credential(ident.id, ident.key), 1, server.zid)
        proved = session.get(key, payload=Request("new-0", auth=[proof]).encode(), timeout=30)
        end = time.monotonic() + 10
        while not server.queue.leases and time.monotonic() < end:
            server.poll(0.01)
        assert len(server.queue.leases) == 1 and len(server.newcomers.held) == 15  # a proven request is never held
        server.close()  # answers the held ones
        answers = [m for h in handlers for m in decoded(h)]
        (item,) = decoded(proved)
    assert isinstance(item, Item) and len(answers) == 20 and all(isinstance(m, NoWork) for m in answers)
    assert sum(m.auth is not None for m in answers) == 5  # five identities given...
    assert all(m.retry_ms == 0 for m in answers if m.auth is None)  # ...fifteen told to ask again, no identity
