"""`coordinator run` with real worker processes on loopback: same seed, same run, whatever
the number of workers and whatever happens to them or to the coordinator."""
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import assert_same_run, free_port, generation_of, reference_run, run_outcome, undisturbed_run, work_answers
from worker.loop import Credentials

RUN = ["--name", "t", "--seed", "11", "--population", "120", "--generations", "10"]
# two generations: the first population's items and offspring items, for the test whose every
# item takes three failure reports (about 5 s a generation)
SHORT = ["--name", "t", "--seed", "11", "--population", "120", "--generations", "2"]
short_reference = reference_run(SHORT, "short_reference")
# forty: room for both local workers to have delivered before one is killed, however slowly they start
LONG = ["--name", "t", "--seed", "11", "--population", "120", "--generations", "40"]
long_reference = reference_run(LONG, "long_reference")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The undisturbed run, with one local worker."""
    return undisturbed_run(tmp_path_factory.mktemp("ref"), RUN)


def test_reference_run_is_complete(reference):
    run_dir, summary = reference
    hist, best = run_outcome(run_dir)
    rows = hist.strip().splitlines()
    assert len(rows) == 11 and rows[0].startswith("generation,best_task1")
    assert len(best) == 10 and summary["generations"] == 10 and summary["agent_steps"] > 0
    # generations 2-10 go out as offspring items: their parents reach the one worker once each
    assert summary["blobs_served"] == 9
    # the scores saved with each best genome are the ones in history.csv
    for k in (1, 10):
        saved = best[f"gen_{k:05d}.npz"]
        assert int(saved["total"]) == int(rows[k].split(",")[4]) and int(saved["generation"]) == k


@pytest.mark.parametrize("workers", [2, 4])
def test_same_seed_same_run_with_more_workers(reference, procs, tmp_path, workers):
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", str(workers))
    assert c.wait() == 0, c.stderr()
    assert_same_run(reference[0], tmp_path / "runs" / "t-11")
    summary = json.loads(c.all_lines[-1])["summary"]
    # how many of the workers got an item before the run's few seconds were over is the machine's
    # business (issue 39: a second worker still starting can find the run done); the run is not
    assert 1 <= summary["workers"] <= workers
    assert 9 <= summary["blobs_served"] <= 9 * workers  # parents once per worker and generation at most
    # the workers the coordinator started itself hold the identities it gave them: none of their
    # results is computed twice, yet the run equals the external workers' below, all checked
    assert summary["rechecks"] == 0 and summary["evaluated_in_process"] == 0


def test_external_workers_and_a_worker_killed_mid_run(reference, procs, tmp_path):
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    w1 = procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)  # w1 is computing the run
    procs.worker(port)
    w1.kill()  # SIGKILL, in the middle of a generation: the second worker finishes the run
    assert c.wait() == 0, c.stderr()
    assert_same_run(reference[0], tmp_path / "runs" / "t-11")
    events = [json.loads(l) for l in (tmp_path / "runs" / "t-11" / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "worker_left" for e in events)
    assert any(e["event"] == "identity_gone" for e in events)  # its identity's token went with its session
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["rechecks"] + summary["evaluated_in_process"] > 0  # workers it did not start are checked


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def test_a_killed_local_worker_process_has_its_leases_requeued_by_its_identitys_token(long_reference, procs,
                                                                                      tmp_path):
    """Issue 27: the identities of the workers a job starts itself are given at their start; a
    local compute process killed mid-run takes its identity tokens with its session, so the job
    requeues its leases as soon as the router tells it (event identity_gone), not after their
    30 s timeout; the run equals an undisturbed one."""
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "2", "--worker-threads", "1")  # two processes
    # both compute processes have delivered (so both hold their tokens: one still compiling the
    # kernel, as on a fresh clone beside other tests, would have none to lose)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2 and '"workers": 2' in l)
    (worker,) = [p for p in _children(c.p.pid) if b"worker" in Path(f"/proc/{p}/cmdline").read_bytes()]
    compute = [p for p in _children(worker) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(compute) == 2
    killed = time.time()
    os.kill(compute[0], 9)
    assert c.wait() == 0, c.stderr()
    assert_same_run(long_reference, tmp_path / "runs" / "t-11")
    events = [json.loads(l) for l in (tmp_path / "runs" / "t-11" / "events.jsonl").read_text().splitlines()]
    gone = [e for e in events if e["event"] == "identity_gone" and e["time"] >= killed - 0.01]
    assert gone and gone[0]["worker"].startswith("local-"), events[-5:]
    print(f"a killed local worker's identity token went {gone[0]['time'] - killed:.3f} s after the kill")


def _items_by_worker(port: int) -> dict[str, int]:
    """Results accepted from each worker, from the job's status."""
    from common.wire.status import JobStatus
    from helpers import client_session

    with client_session(port) as s:
        for r in s.get("tmaze/job/*/status", timeout=5):
            if r.ok is not None:
                return {w.id: w.items for w in JobStatus.decode(r.ok.payload.to_bytes()).workers}
    return {}


def test_worker_joining_mid_run_gets_work(procs, tmp_path):
    """A worker that joins a running GA's pool gets items from then on: between two looks at
    the job's status, 20 generations apart, both workers delivered more.  (The run is stopped,
    Ctrl-C, after that: its generations only leave room for the late worker, however fast it runs.)"""
    import signal

    port = free_port()
    run = ["--name", "late", "--seed", "5", "--population", "120", "--generations", "100000"]  # stopped (Ctrl-C)
    c = procs.coordinator(tmp_path / "runs", *run, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    procs.worker(port)
    line = c.wait_line(lambda l: '"workers": 2' in l, timeout=60)
    joined_at = generation_of(line)
    assert c.p.poll() is None, "the run ended before the late worker joined"
    c.wait_line(lambda l: (generation_of(l) or 0) >= joined_at + 5)
    first = _items_by_worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= joined_at + 25)
    then = _items_by_worker(port)
    c.kill(signal.SIGINT)
    assert c.wait() == 130, c.stderr()
    assert len(first) == 2 and then.keys() == first.keys(), (first, then)
    assert all(then[w] > first[w] for w in first), (first, then)


def test_coordinator_killed_then_resumed(reference, procs, tmp_path):
    port = free_port()
    workers = procs.worker(port, 2)
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 4)
    c.kill()
    c.wait()
    run_dir = tmp_path / "runs" / "t-11"
    c2 = procs.start(["-m", "coordinator", "run", "--resume", str(run_dir), "--quiet", "--jsonl", "--workers", "0",
                      "--listen", f"tcp/127.0.0.1:{port}"], "resumed")
    assert c2.wait() == 0, c2.stderr()
    assert_same_run(reference[0], run_dir)
    assert workers.p.poll() is None  # the workers lived through it


def test_no_worker_is_reported_and_the_run_waits(reference, procs, tmp_path):
    port = free_port()
    c = procs.start(["-m", "coordinator", "--log-level", "WARNING", "run", "--out", str(tmp_path / "runs"), *RUN,
                     "--quiet", "--jsonl", "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}"], "lonely")
    end = time.time() + 30
    while "no worker connected" not in c.stderr() and time.time() < end:
        time.sleep(0.3)
    assert "no worker connected" in c.stderr()
    assert c.p.poll() is None  # still waiting
    procs.worker(port)
    assert c.wait() == 0, c.stderr()
    assert_same_run(reference[0], tmp_path / "runs" / "t-11")


def test_existing_run_dir_and_corrupt_or_foreign_checkpoint_are_refused(reference, procs, tmp_path):
    import shutil

    run_dir = tmp_path / "copy-11"
    shutil.copytree(reference[0], run_dir)
    c = procs.start(["-m", "coordinator", "run", "--out", str(tmp_path), "--name", "copy", "--seed", "11",
                     "--workers", "0"], "exists")
    assert c.wait(60) == 2 and "already holds a run" in c.stderr()
    (run_dir / "checkpoint.npz").write_bytes(b"not a zip file")
    c = procs.start(["-m", "coordinator", "run", "--resume", str(run_dir), "--workers", "0"], "corrupt")
    assert c.wait(60) == 2
    assert "corrupt" in c.stderr() and "Traceback" not in c.stderr()
    # a checkpoint of another run (other seed) is refused too
    other = tmp_path / "other-12"
    shutil.copytree(reference[0], other)
    settings = json.loads((other / "settings.json").read_text())
    settings["spec"]["ga"]["seed"] = 12
    from coordinator.spec import RunSpec

    settings["spec_hash"] = RunSpec.from_json(settings["spec"]).hash()
    (other / "settings.json").write_text(json.dumps(settings))
    c = procs.start(["-m", "coordinator", "run", "--resume", str(other), "--workers", "0"], "foreign")
    assert c.wait(60) == 2 and "another run" in c.stderr() and "Traceback" not in c.stderr()


def _garbage_requests():
    import msgpack

    from common.wire.envelope import VERSION, Request, Result
    from common.wire.tmaze import GAScores

    good_result = Result("x", 1, 1, bytes(16), "ok", agent_steps=1, elapsed_s=0.1,
                         body=GAScores(np.array([[1, 2, 3, 6]])).encode()).to_obj()
    yield b"\x00\xffgarbage"
    yield Request("w-evil").encode()[:-3]  # truncated msgpack
    yield msgpack.packb({"v": VERSION + 1, "t": "req", "worker": "w-evil"})  # wrong version
    yield msgpack.packb({"v": VERSION, "t": "req", "worker": "w-evil",
                         "result": dict(good_result, lease=b"\x00" * 7)})  # wrong length
    yield msgpack.packb({"v": VERSION, "t": "req", "worker": "w-evil",
                         "result": dict(good_result, elapsed_s=float("nan"))})  # NaN
    yield msgpack.packb({"v": VERSION, "t": "req", "worker": "w-evil",
                         "result": dict(good_result, body=b"\x00" * 9)})  # foreign job, garbage body


def _garbage_items():
    import msgpack

    from common.model.params import ModelParams
    from common.wire.envelope import Item
    from common.wire.tmaze import GAPayload

    chunk = GAPayload(np.zeros((2, 360)), {"task1": np.arange(1, 11), "task2": np.arange(1, 11),
                                         "task3": np.ones((10, 2), int)}, ModelParams())
    body = msgpack.unpackb(chunk.encode(), raw=False)
    nan = np.zeros((2, 360))
    nan[0, 3] = np.nan

    def item(b):
        return Item("evil", 1, 1, bytes(16), "ga", b).encode()

    good = item(chunk.encode())
    obj = msgpack.unpackb(good, raw=False)
    return [b"junk", good[:-5], msgpack.packb(dict(obj, v=7), use_bin_type=True),
            item(msgpack.packb(dict(body, genomes=b"\x00" * 100), use_bin_type=True)),
            item(msgpack.packb(dict(body, genomes=nan.tobytes()), use_bin_type=True))]


def test_bad_messages_to_coordinator_and_workers_are_dropped(reference, procs, tmp_path):
    import zenoh

    from common.wire.zconfig import make_config

    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    w = procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    cfg = make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    replies_err = 0
    with zenoh.open(cfg) as s:
        for payload in list(_garbage_requests()) * 3:
            for reply in s.get("tmaze/job/*/work", payload=payload, timeout=5):
                replies_err += reply.ok is None
        # then pose as a job and answer the workers' polls with garbage items
        evil = s.declare_queryable("tmaze/job/evil/work")
        bad_items = _garbage_items()
        served = 0
        end = time.time() + 3
        while time.time() < end:
            q = evil.try_recv()
            if q is None:
                time.sleep(0.005)
                continue
            with q:
                q.reply("tmaze/job/evil/work", bad_items[served % len(bad_items)])
            served += 1
        evil.undeclare()
    assert c.wait() == 0, c.stderr()
    assert w.p.poll() is None, "the worker died of a bad message"
    assert replies_err >= 5  # the coordinator answered garbage with an error reply
    assert served >= 1 and ("malformed reply" in w.stderr() or "cannot be computed" in w.stderr())
    assert_same_run(reference[0], tmp_path / "runs" / "t-11")
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["bad_messages"] >= 5


def test_items_held_by_a_vanished_worker_are_requeued(reference, procs, tmp_path):
    import zenoh

    from common.wire import keys
    from common.wire.envelope import Item
    from common.wire.zconfig import make_config

    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        taken = []
        creds = Credentials()  # the identity the job gives it on first contact, as a worker keeps it
        end = time.time() + 60
        while not taken and time.time() < end:
            taken = [m for m in work_answers(s, "fake-1", creds, timeout=5) if isinstance(m, Item)]
            time.sleep(0.05)
        assert taken, "the coordinator never handed out an item"
        it = taken[0]
        cred = creds.data[(it.job, None)][0]  # as a worker does: the token of that identity
        s.liveliness().declare_token(keys.identity_token("tmaze", it.job, cred.id, cred.alive_tag(it.job)))
        time.sleep(0.5)
    # the fake worker's session ends holding its item: its identity token goes with it
    procs.worker(port)
    assert c.wait() == 0, c.stderr()
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["items_requeued"] >= 1
    events = [json.loads(l) for l in (tmp_path / "runs" / "t-11" / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "identity_gone" and e["worker"].startswith("fake-1#") and e["requeued"] >= 1
               for e in events)
    assert_same_run(reference[0], tmp_path / "runs" / "t-11")


def test_sweep_sharing_the_pool_with_a_run_mixes_nothing(reference, procs, tmp_path):
    """A sweep joins a running GA's pool: the run's generations are still those of the
    undisturbed reference (draws depend on seed and generation only), and the sweep's numbers
    equal the same episodes computed in-process."""
    import signal

    from common.model.genome import load_genome
    from coordinator.analysis.sweeps import Sweeper, sweep_single

    port = free_port()
    run = ["--name", "t", "--seed", "11", "--population", "120", "--generations", "100000"]  # stopped (Ctrl-C)
    c = procs.coordinator(tmp_path / "runs", *run, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    genome = reference[0] / "best" / "gen_00010.npz"
    s = procs.start(["-m", "coordinator", "sweep", "single", "--genome", str(genome), "--episodes", "5",
                     "--levels", "0,0.3", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "an"),
                     "--quiet"], "sweep")
    assert s.wait(300) == 0, s.stderr()
    assert c.p.poll() is None, "the run ended before the sweep: no overlap was tested"
    c.wait_line(lambda l: (generation_of(l) or 0) >= 10)  # then the run is stopped (Ctrl-C): its
    c.kill(signal.SIGINT)  # its generations only leave room for the sweep
    assert c.wait() == 130, c.stderr()
    ref_hist, ref_best = run_outcome(reference[0])
    hist, best = run_outcome(tmp_path / "runs" / "t-11")
    assert hist.splitlines()[:11] == ref_hist.splitlines()
    for name in ref_best:
        assert all(np.array_equal(ref_best[name][k], best[name][k]) for k in ref_best[name])
    local = sweep_single(Sweeper(load_genome(genome)[None, :], seed=0), 0, (0.0, 0.3), episodes=5)
    rows = (tmp_path / "an" / "single.csv").read_text().splitlines()[1:]
    got = np.array([[float(v) for v in r.split(",")[4:]] for r in rows]).reshape(2, 2, 30, 3)
    assert np.array_equal(got, local)


def test_items_reported_failed_everywhere_are_computed_by_the_coordinator(short_reference, procs, tmp_path):
    """Workers report items they cannot compute; the coordinator requeues them and, after the
    same range was reported failed three times, computes it itself (issue 20: a batch never gives
    up on workers' say-so): the run ends with the undisturbed history, the reporters quarantined.
    (A range the coordinator cannot compute either stops the run with its error: test_pool.py.)
    Two generations: the initial population's items and offspring items."""
    import zenoh

    from common.wire.envelope import Item, Result
    from common.wire.zconfig import make_config

    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *SHORT, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    failed = 0
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        token = s.liveliness().declare_token("tmaze/worker/broken-1")
        pending = None
        end = time.time() + 60
        k = 0
        while c.p.poll() is None and time.time() < end:
            k += 1  # broken workers under a new identity every time: one alone would only be dropped
            answers = work_answers(s, f"broken-{k % 3}", Credentials(), pending, timeout=5)
            pending = None
            for msg in answers:
                if isinstance(msg, Item):
                    pending = Result(msg.job, msg.item, msg.batch, msg.lease, "error",
                                     error="RuntimeError: simulated failure")
                    failed += 1
            time.sleep(0.05)
        token.undeclare()
    assert c.wait(120) == 0, c.stderr()
    assert_same_run(short_reference, tmp_path / "runs" / "t-11")
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["liars"] and summary["evaluated_in_process"] > 0 and "is quarantined" in c.stderr()
    assert "Traceback" not in c.stderr() and failed >= 3


def test_worker_reports_an_item_it_cannot_compute():
    """The worker survives a failing computation and sends the error to the item's job."""
    import threading

    import zenoh

    from common.wire.envelope import Item, NoWork, Request
    from common.wire.zconfig import make_config
    from worker import loop

    def broken(kind, body, fetch):
        raise FloatingPointError("kernel exploded")

    port = free_port()
    item = Item("jx", 7, 1, bytes(range(16)), "ga", b"whatever").encode()
    seen = []
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as s:
        q = s.declare_queryable("tmaze/job/jx/work")
        stop = threading.Event()
        with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as ws:
            t = threading.Thread(target=loop.serve, args=(ws, "tmaze", "w-test", broken, stop), daemon=True)
            t.start()
            handed = False
            end = time.time() + 30
            while time.time() < end and not any(r.result is not None for r in seen):
                query = q.try_recv()
                if query is None:
                    time.sleep(0.01)
                    continue
                with query:
                    req = Request.decode(query.payload.to_bytes())
                    seen.append(req)
                    query.reply("tmaze/job/jx/work", NoWork("jx", 50).encode() if handed else item)
                    handed = True
            stop.set()
            t.join(15)
    results = [r.result for r in seen if r.result is not None]
    assert results and results[0].kind == "error" and results[0].item == 7
    assert results[0].lease == bytes(range(16))  # the error answers for the lease it was given
    assert "kernel exploded" in results[0].error


def test_local_workers_stop_when_their_coordinator_is_killed(procs, tmp_path):
    """`coordinator run` starts its workers in their own session; if the coordinator dies
    without cleaning up (SIGKILL), they notice and stop instead of running on as orphans."""
    import subprocess as sp

    c = procs.coordinator(tmp_path / "runs", "--name", "orphan", "--seed", "1", "--population", "60",
                          "--generations", "100000", "--workers", "1")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 1)
    pid = c.p.pid

    def workers():
        out = sp.run(["pgrep", "-f", "--", f"parent-pid {pid}( |$)"], capture_output=True, text=True).stdout
        return [int(x) for x in out.split()]

    assert workers(), "no local worker found"
    c.kill()  # the coordinator's own group only: its workers live in another session
    c.wait(30)
    end = time.time() + 30
    while workers() and time.time() < end:
        time.sleep(0.2)
    left = workers()
    for p in left:  # do not leave them behind even if the test fails
        os.kill(p, 9)
    assert not left, "local workers outlived their coordinator"


def test_checkpoints_are_rate_limited_but_written_when_a_run_stops(reference, tmp_path, monkeypatch):
    """The population is checkpointed at most every CHECKPOINT_S seconds, and always when the
    run stops or ends; a resume from the stop gives the undisturbed run."""
    from coordinator.ga import run as garun
    from coordinator.ga.rundir import RunDir
    from coordinator.pool.session import PoolSettings, Transport
    from coordinator.spec import RunSpec

    saved = []
    real = RunDir.save_checkpoint
    monkeypatch.setattr(RunDir, "save_checkpoint", lambda self, g, pop: (saved.append(g), real(self, g, pop)))
    monkeypatch.setattr(garun, "CHECKPOINT_S", 1e9)
    spec = RunSpec().with_flat({"name": "t", "seed": 11, "population": 120, "generations": 10})
    tr = Transport(PoolSettings(workers=1))
    s = garun.run(spec, tr, out=tmp_path, quiet=True, stop_after=4)
    assert saved == [1, 5] and s["last_generation"] == 4  # at the start, and at the stop
    garun.run(spec, tr, resume=Path(s["run_dir"]), quiet=True)
    assert saved == [1, 5, 11]  # and at the end
    assert_same_run(reference[0], Path(s["run_dir"]))


def test_bench_measures_the_kernel_on_a_runs_own_population(reference):
    """K_run of docs/PERFORMANCE.md: the run's last checkpoint, its maze and arrangements."""
    import subprocess
    import sys

    from helpers import ROOT

    out = subprocess.run([sys.executable, "-m", "coordinator", "bench", "--run", str(reference[0]), "--json"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["generation"] == 11 and res["genomes"] == 120 and res["agent_steps"] > 0
    assert res["agent_steps_per_s_1core"] > 0
    bad = subprocess.run([sys.executable, "-m", "coordinator", "bench", "--run", str(reference[0].parent)],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
