"""`coordinator status`: every job (a run, a study, a sweep) answers with its progress and the
workers that computed for it; the page redraws in a terminal."""
import json
import os
import pty
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from common.wire.status import JobStatus, WorkerStatus
from helpers import ROOT, free_port, generation_of

LONG = ["--name", "st", "--seed", "4", "--population", "120", "--generations", "100000"]


def status(port, *args, timeout=60):
    out = subprocess.run([sys.executable, "-m", "coordinator", "status", "--connect", f"tcp/127.0.0.1:{port}", *args],
                         capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return out.stdout


def wait_status(port, pred, *args, seconds=60.0):
    end = time.time() + seconds
    while time.time() < end:
        got = json.loads(status(port, "--json", *args))
        if pred(got):
            return got
        time.sleep(0.5)
    raise AssertionError(f"status never matched: {got}")


def test_status_message_round_trips_and_refuses_garbage():
    st = JobStatus("j-1", "run", "tmaze", 3, 12, 1500, "generation", 40, 2, 900, 1, 1.5e7, 30.0, 5.0,
                   [WorkerStatus("host-1-abc", "host", 20, 10**6, 1e6, 0.2, 0, 1)])
    assert JobStatus.decode(st.encode()) == st
    from common.wire.codec import ProtocolError, pack

    for bad in (dict(st.to_obj(), rate=float("nan")), dict(st.to_obj(), kind="bogus"), dict(st.to_obj(), seed=-1)):
        with pytest.raises(ProtocolError):
            JobStatus.decode(pack({"v": 2, "t": "status", **bad}))


def test_identities_that_have_not_delivered_are_a_count_in_the_status_table_and_json():
    """The status lists the workers that delivered and counts the others (`other_workers`), so its
    size does not grow with made-up ids; the count is bounded on decode and shown by the command."""
    import zenoh

    from common.wire.codec import ProtocolError, pack
    from common.wire.envelope import Request
    from common.wire.zconfig import make_config
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import PoolServer
    from coordinator.status import as_json, render

    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"])) as session:
        server = PoolServer(session, "tmaze-test", WorkQueue("job-o", ItemPolicy()))
        handlers = [session.get("tmaze-test/job/job-o/work", payload=Request(f"made-up-{k}").encode(), timeout=2)
                    for k in range(25)]
        end = time.monotonic() + 5
        while len(server.idents) < 25 and time.monotonic() < end:
            server.poll(0.01)
        for h in handlers:
            list(h)
        st = server.status()
        tallied = len(server.tally.workers)
        server.close()
    assert st.workers == [] and st.other_workers == 25  # 25 identities asked, none delivered
    assert tallied == 0  # (a tally is made at a worker's first result: a flood of identities makes none)
    back = JobStatus.decode(st.encode())
    assert back == st and back.other_workers == 25
    obj = st.to_obj()
    for bad in (-1, 2**62 + 1, True, 1.5, "3"):
        with pytest.raises(ProtocolError):
            JobStatus.decode(pack({"v": 2, "t": "status", **dict(obj, other_workers=bad)}))
    del obj["other_workers"]  # a job of an older version: none counted
    assert JobStatus.decode(pack({"v": 2, "t": "status", **obj})).other_workers == 0
    assert as_json([st])["jobs"][0]["other_workers"] == 25
    text = render([st])
    header, row = text.splitlines()[:2]
    assert header.split()[-2:] == ["other", "ids"] and row.split()[-1] == "25"
    assert "25 identities that have not delivered" in text


def test_status_lists_the_run_its_generation_and_both_workers(procs, tmp_path):
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    procs.worker(port)
    procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 3)
    got = wait_status(port, lambda s: len(s["workers"]) == 2 and all(w["items"] > 0 for w in s["workers"]))
    (job,) = got["jobs"]
    assert job["kind"] == "run" and job["name"] == "st" and job["seed"] == 4 and job["unit"] == "generation"
    assert job["done"] >= 3 and job["total"] == 100000 and job["items_done"] > 0
    assert {w["job"] for w in got["workers"]} == {job["job"]}
    assert all(w["agent_steps"] > 0 and w["errors"] == 0 for w in got["workers"])
    text = status(port)
    assert job["job"] in text and "worker" in text and "generation" in text
    procs.start(["-m", "coordinator", "run", "--out", str(tmp_path / "r2"), "--name", "idle", "--workers", "0",
                 "--connect", f"tcp/127.0.0.1:{port}", "--quiet"], "second")  # a second job on the network
    got = wait_status(port, lambda s: len(s["jobs"]) == 2)
    assert {j["name"] for j in got["jobs"]} == {"st", "idle"}
    c.stop()  # the router goes with it: status says so in one line
    out = subprocess.run([sys.executable, "-m", "coordinator", "status", "--connect", f"tcp/127.0.0.1:{port}",
                          "--connect-timeout", "1"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and "cannot reach the Zenoh network" in out.stderr and "Traceback" not in out.stderr


def test_status_finds_a_running_run_by_its_directory_or_by_looking_here(procs, tmp_path):
    """A run made with no endpoint given listens on a free port: `status RUN_DIR` and a plain
    `status` in the directory the run writes under find it; a dead endpoint is one plain line."""
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "1")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    run = tmp_path / "runs" / "st-4"
    assert (run / ".lock").exists()

    def ask(*args, cwd=ROOT):
        return subprocess.run([sys.executable, "-m", "coordinator", "status", "--json", *args], capture_output=True,
                              text=True, timeout=60, cwd=cwd, env=dict(os.environ, PYTHONPATH=str(ROOT)))

    by_dir = ask(str(run))
    assert by_dir.returncode == 0, by_dir.stderr
    assert [j["name"] for j in json.loads(by_dir.stdout)["jobs"]] == ["st"]
    here = ask(cwd=tmp_path)
    assert here.returncode == 0, here.stderr
    assert [j["name"] for j in json.loads(here.stdout)["jobs"]] == ["st"]
    c.stop()
    assert not (run / ".lock").exists()  # its lock goes with it
    dead = ask(str(run), "--connect-timeout", "1")
    assert dead.returncode == 2 and "cannot reach the Zenoh network at tcp/127.0.0.1:" in dead.stderr
    assert ".rs:" not in dead.stderr and len(dead.stderr.splitlines()) == 1
    nothing = ask(str(tmp_path))
    assert nothing.returncode == 2 and "not a run or study directory" in nothing.stderr


def test_a_study_and_a_sweep_answer_too(procs, tmp_path):
    port = free_port()
    toml = tmp_path / "s.toml"
    toml.write_text('name = "stat"\nseeds = [1]\n[settings]\npopulation = 60\ngenerations = 100000\n')
    procs.start(["-m", "coordinator", "study", str(toml), "--out", str(tmp_path / "study"), "--quiet",
                 "--workers", "1", "--listen", f"tcp/127.0.0.1:{port}"], "study")
    got = wait_status(port, lambda s: any(j["kind"] == "study" and j["done"] > 0 for j in s["jobs"]))
    assert got["jobs"][0]["name"] == "stat" and got["jobs"][0]["unit"] == "generation"
    g = tmp_path / "g.npz"
    from common.model.genome import random_genomes, save_genome

    save_genome(g, random_genomes(np.random.default_rng(1), 1)[0])
    procs.start(["-m", "coordinator", "sweep", "task3", "--genome", str(g), "--levels", "0,0.5", "--episodes", "200",
                 "--quiet", "--workers", "0", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "an")],
                "sweep")
    got = wait_status(port, lambda s: any(j["kind"] == "sweep" for j in s["jobs"]))
    sweep = next(j for j in got["jobs"] if j["kind"] == "sweep")
    assert sweep["unit"] == "episode" and "g" in sweep["name"]


def test_watch_redraws_the_page_in_a_terminal(procs, tmp_path):
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "1", "--listen", f"tcp/127.0.0.1:{port}")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    pid, fd = pty.fork()
    if pid == 0:  # the child: `coordinator status --watch` on a terminal
        os.chdir(ROOT)
        os.execv(sys.executable, [sys.executable, "-m", "coordinator", "status", "--watch",
                                  "--connect", f"tcp/127.0.0.1:{port}"])
    screen = b""
    try:
        end = time.time() + 30
        while time.time() < end and screen.count(b"coordinator status") < 3:
            if select.select([fd], [], [], 0.5)[0]:
                try:
                    screen += os.read(fd, 65536)
                except OSError:
                    break
        os.kill(pid, signal.SIGINT)
        _, code = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    text = screen.decode(errors="replace")
    assert text.count("coordinator status") >= 3, text[-2000:]  # redrawn every second
    assert "\x1b[2J" in text and "generation" in text and "worker" in text
    assert os.WIFEXITED(code) and os.WEXITSTATUS(code) == 0  # Ctrl-C ends it cleanly


def test_rogue_status_answers_are_dropped_and_counted_and_the_real_job_still_shown(procs, tmp_path):
    """A rogue queryable on every job's status key answers every status query with garbage, a
    message larger than any message may be and statuses on the wrong keys, all under the real
    job's key or its own, and an error; the real run beside it is still listed, with its worker,
    and the bad answers are dropped and counted (not shown as jobs)."""
    import threading

    import zenoh

    from common.wire.codec import MAX_MESSAGE_BYTES
    from common.wire.zconfig import make_config

    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "1", "--listen", f"tcp/127.0.0.1:{port}")
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    real = wait_status(port, lambda s: len(s["jobs"]) == 1 and len(s["workers"]) == 1)["jobs"][0]["job"]
    forged = JobStatus("forged", "run", "forged", 1, 1, 2, "generation", 0, 0, 0, 0, 0.0, None, 1.0)
    impostor = JobStatus(real, "run", "impostor", 1, 1, 2, "generation", 0, 0, 0, 0, 0.0, None, 1.0)
    answered = threading.Event()
    mine = f"tmaze/job/{real}/status"

    def rogue(query):
        query.reply(mine, b"\xc1 not msgpack at all")
        query.reply(mine, b"\x00" * (MAX_MESSAGE_BYTES + 1))
        query.reply(mine, forged.encode())  # job "forged" under the real job's key
        query.reply("tmaze/job/rogue/status", impostor.encode())  # the real job's id under another key
        query.reply_err("rogue error")
        answered.set()

    session = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        queryable = session.declare_queryable("tmaze/job/*/status", rogue)
        time.sleep(1.0)  # the router knows the queryable
        for attempt in range(5):
            out = subprocess.run([sys.executable, "-m", "coordinator", "status", "--connect",
                                  f"tcp/127.0.0.1:{port}", "--json", "--timeout", "5"],
                                 capture_output=True, text=True, timeout=120, cwd=ROOT)
            assert out.returncode == 0, out.stderr
            got = json.loads(out.stdout)
            if got.get("dropped", 0) >= 5:
                break
        assert answered.is_set()
        assert [j["job"] for j in got["jobs"]] == [real], got
        assert len(got["workers"]) == 1 and got["workers"][0]["job"] == real
        assert got["dropped"] == 5, got  # garbage, huge, two on the wrong key, an error
        assert "Traceback" not in out.stderr
        text = subprocess.run([sys.executable, "-m", "coordinator", "status", "--connect", f"tcp/127.0.0.1:{port}",
                               "--timeout", "5"], capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert text.returncode == 0 and real in text.stdout and "forged" not in text.stdout, text.stderr
        assert "impostor" not in text.stdout and "5 answers dropped" in text.stdout
        queryable.undeclare()
    finally:
        session.close()
