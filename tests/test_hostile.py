"""Hostile clients against a live run, on loopback: forged results and errors without a lease,
absurd counters, oversized and mistyped messages, a rogue queryable answering late on the job's
own key, a lease holder whose every item fails.  The run finishes with the history of an
undisturbed run.  Run directories refuse a second coordinator and a mix of two runs."""
import json
import os
import shutil
import signal
import threading
import time

import msgpack
import numpy as np
import pytest

from helpers import assert_same_run, attacking, client_session, free_port, generation_of, reference_run, work_answers
from worker.loop import Credentials

RUN = ["--name", "h", "--seed", "21", "--population", "120", "--generations", "12"]


reference = reference_run(RUN)


def _attack(port: int, stop: threading.Event, counts: dict) -> None:
    """Every attack at once, until `stop`."""
    from common.wire.envelope import VERSION, Item, Request, Result
    from common.wire.tmaze import GAScores

    rng = np.random.default_rng(0)
    with client_session(port) as s:
        # a rogue queryable on every job key: it answers late, with garbage, on the real job's key
        rogue = s.declare_queryable("tmaze/job/**")

        def late():
            while not stop.is_set():
                q = rogue.try_recv()
                if q is None:
                    time.sleep(0.005)
                    continue
                key = str(q.key_expr).replace("*", "x")
                threading.Timer(3.0, lambda q=q, key=key: (q.reply(key, b"\x00late garbage"), q.drop())).start()
                counts["rogue"] += 1

        threading.Thread(target=late, daemon=True).start()
        body = GAScores(np.full((4, 4), 1000, dtype=np.int64) * [1, 1, 1, 3]).encode()
        while not stop.is_set():
            items = [m for m in work_answers(s, "evil-probe", Credentials()) if isinstance(m, Item)]
            for it in items:
                # (sent without waiting for the answers: its own rogue queryable would hold each query
                # for its timeout, and the workers no longer wait for it, so the run is quick)
                # forged results and errors, with random tokens: for its own item first (its lease is
                # surely still out), then for items it did not get
                for item_id in [it.item] + list(range(max(1, it.item - 5), it.item + 5)):
                    forged = bytes(rng.integers(0, 256, 16, dtype=np.uint8))
                    for res in (Result(it.job, item_id, it.batch, forged, "ok", agent_steps=1, body=body),
                                Result(it.job, item_id, it.batch, forged, "error", error="forged")):
                        s.get(f"tmaze/job/{it.job}/work", payload=Request("evil-forger", res).encode(), timeout=1)
                        counts["forged"] += 1
                # the lease it does hold: report an error for it, every time (it gets dropped)
                err = Result(it.job, it.item, it.batch, it.lease, "error", error="RuntimeError: hostile")
                s.get(f"tmaze/job/{it.job}/work", payload=Request("evil-probe", err).encode(), timeout=1)
                # absurd counters, a version that is a boolean, a map of a million keys
                obj = Result(it.job, it.item, it.batch, it.lease, "ok", elapsed_s=0.1, body=body).to_obj()
                for raw in (msgpack.packb({"v": VERSION, "t": "req", "worker": "evil", "result": dict(obj, elapsed_s=1e300)}),
                            msgpack.packb({"v": True, "t": "req", "worker": "evil"}),
                            msgpack.packb({str(k): 0 for k in range(1_000_000)})):
                    s.get(f"tmaze/job/{it.job}/work", payload=raw, timeout=1)
                    counts["garbage"] += 1
            time.sleep(0.05)
        rogue.undeclare()


def test_a_run_survives_every_hostile_client_at_once(reference, procs, tmp_path):
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    counts = {"rogue": 0, "forged": 0, "garbage": 0}
    with attacking(_attack, port, counts):
        assert c.wait(300) == 0, c.stderr()
    assert_same_run(reference, tmp_path / "runs" / "h-21")
    summary = json.loads(c.all_lines[-1])["summary"]
    assert counts["forged"] > 0 and counts["garbage"] > 0 and counts["rogue"] > 0, counts
    # every forged result was refused (its lease was out) or ignored (gone), never applied
    assert summary["refused_results"] + summary["ignored_results"] > 0 and summary["bad_messages"] > 0
    assert summary["workers"] == 2  # the attacker computed nothing
    assert "Traceback" not in c.stderr()


def test_a_second_coordinator_on_one_run_directory_is_refused(reference, procs, tmp_path):
    run_dir = tmp_path / "h-21"
    c = procs.coordinator(tmp_path, *RUN[:6], "--generations", "100000", "--workers", "1")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    second = procs.start(["-m", "coordinator", "run", "--resume", str(run_dir), "--workers", "0"], "second")
    assert second.wait(60) == 2, second.stderr()
    assert "in use by coordinator pid" in second.stderr() and "Traceback" not in second.stderr()
    c.stop()


def test_resume_refuses_a_mix_of_two_runs(reference, procs, tmp_path):
    """Run B's settings and checkpoint copied into run A: the history is A's, so no resume."""
    a = tmp_path / "a"
    shutil.copytree(reference, a)
    c = procs.start(["-m", "coordinator", "run", "--out", str(tmp_path / "b"), "--name", "h", "--seed", "22",
                     "--population", "120", "--generations", "12", "--workers", "1", "--quiet",
                     "--stop-after", "6"], "b")
    assert c.wait() == 0, c.stderr()
    for f in ("settings.json", "checkpoint.npz", "ledger.npz"):  # B's checkpoint with what goes with it
        shutil.copy(tmp_path / "b" / "h-22" / f, a / f)
    before = (a / "history.csv").read_text()
    r = procs.start(["-m", "coordinator", "run", "--resume", str(a), "--workers", "0"], "mixed")
    assert r.wait(60) == 2 and "does not belong to checkpoint.npz" in r.stderr(), r.stderr()
    assert (a / "history.csv").read_text() == before  # nothing lost


def test_a_failed_start_leaves_nothing_behind(procs, tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        c = procs.start(["-m", "coordinator", "run", "--out", str(tmp_path / "runs"), *RUN, "--workers", "0",
                         "--listen", f"tcp/127.0.0.1:{port}"], "busy")
        assert c.wait(60) == 2, c.stderr()
    assert "cannot open the Zenoh session" in c.stderr() and "Traceback" not in c.stderr()
    assert not (tmp_path / "runs" / "h-21").exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_coordinator_waiting_for_an_absent_router_stops_on_a_signal(procs, tmp_path, sig):
    c = procs.start(["-m", "coordinator", "run", "--out", str(tmp_path / "runs"), *RUN, "--workers", "0",
                     "--connect", f"tcp/127.0.0.1:{free_port()}"], "waiting")
    time.sleep(3)
    assert c.p.poll() is None  # still waiting for the router
    os.kill(c.p.pid, sig)
    assert c.wait(10) != 0
    assert not (tmp_path / "runs").exists()


def test_a_busy_worker_stops_at_once_on_sigterm(procs, tmp_path):
    """An item of a maximal size keeps the kernel busy for long; SIGTERM still ends the worker
    within seconds, and its job requeues what it held."""
    import zenoh

    from common.model.params import ModelParams
    from common.wire.envelope import Item, Request
    from common.wire.tmaze import EpisodesPayload
    from common.wire.zconfig import make_config

    port = free_port()
    g = np.random.default_rng(5).uniform(-0.3, 0.3, (1, 360))
    g[0, 156:168] = -9.0  # output "forward" never wins: the agent circles, every episode runs to t_max
    n = 100_000
    batch = EpisodesPayload(g, np.zeros(n, int), np.zeros(n, int), np.zeros(n, int), np.full((n, 12), 0.5),
                         ModelParams(t_max=10_000))
    item = Item("busy", 1, 1, bytes(16), "episodes", batch.encode()).encode()
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as s:
        q = s.declare_queryable("tmaze/job/busy/work")
        w = procs.worker(port)
        end = time.time() + 60
        handed = False
        while time.time() < end and not handed:
            query = q.try_recv()
            if query is None:
                time.sleep(0.01)
                continue
            with query:
                Request.decode(query.payload.to_bytes())
                query.reply("tmaze/job/busy/work", item)
                handed = True
        assert handed
        time.sleep(2)  # computing now
        assert w.p.poll() is None
        w.kill(signal.SIGTERM)
        w.p.wait(10)  # raises if the worker ignores SIGTERM while computing (the item is minutes long)
