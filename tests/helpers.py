"""Processes on loopback for end-to-end tests: coordinators and workers, always stopped."""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


class Clock:
    """A clock a test sets by hand (`clock.t = ...`), for code that takes a `clock` callable."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process in its own process group, its stdout lines in a queue, stderr in a file."""

    def __init__(self, args: list[str], log: Path, env=None):
        self.args = args
        self.log_path = log
        self.err = open(log, "ab")
        self.p = subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=self.err,
                                  stdin=subprocess.DEVNULL, cwd=ROOT, start_new_session=True,
                                  env={**os.environ, **(env or {})})
        self.lines: queue.Queue = queue.Queue()
        self.all_lines: list[str] = []
        self.pump = threading.Thread(target=self._pump, daemon=True)
        self.pump.start()

    def _pump(self):
        for raw in self.p.stdout:
            line = raw.decode(errors="replace").rstrip("\n")
            self.all_lines.append(line)
            self.lines.put(line)

    def wait_line(self, pred, timeout=120.0) -> str:
        end = time.time() + timeout
        while time.time() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    raise AssertionError(f"process ended ({self.p.returncode}) before the line; log:\n{self.stderr()}")
                continue
            if pred(line):
                return line
        raise AssertionError(f"timed out waiting for a line; log:\n{self.stderr()}")

    def stderr(self) -> str:
        try:
            return Path(self.log_path).read_text()[-4000:]
        except OSError:
            return ""

    def wait(self, timeout=300.0) -> int:
        try:
            code = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"process did not finish in {timeout} s; log:\n{self.stderr()}") from None
        self.pump.join(10)  # every line of stdout read before anyone looks at all_lines
        return code

    def kill(self, sig=signal.SIGKILL):
        try:
            os.killpg(self.p.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self):
        if self.p.poll() is None:
            self.kill(signal.SIGTERM)
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                pass
        self.kill(signal.SIGKILL)
        try:
            self.p.wait(5)
        except subprocess.TimeoutExpired:
            pass
        self.err.close()


class Procs:
    """Every process a test starts; `close()` stops them all."""

    def __init__(self, tmp: Path):
        self.tmp = Path(tmp)
        self.procs: list[Proc] = []

    def start(self, args, name, env=None) -> Proc:
        p = Proc(args, self.tmp / f"{name}-{len(self.procs)}.log", env)
        self.procs.append(p)
        return p

    def coordinator(self, out: Path, *args) -> Proc:
        return self.start(["-m", "coordinator", "run", "--out", str(out), "--quiet", "--jsonl", *args], "coordinator")

    def worker(self, port: int, jobs: int = 1, *args) -> Proc:
        return self.start(["-m", "worker", "--connect", f"tcp/127.0.0.1:{port}", "--jobs", str(jobs), *args], "worker")

    def close(self):
        for p in self.procs:
            p.stop()


def client_session(port: int):
    """A Zenoh client session to the router on 127.0.0.1:`port` (what an attacker or a probe opens)."""
    import zenoh

    from common.wire.zconfig import make_config

    return zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))


def decoded(replies, kind=None) -> list:
    """The messages of a query's good replies that decode (and are of `kind`, if given); the
    others are skipped, as a worker skips them."""
    from common.wire.envelope import decode_reply

    out = []
    for r in replies:
        if r.ok is None:
            continue
        try:
            msg = decode_reply(r.ok.payload.to_bytes())
        except Exception:
            continue
        if kind is None or isinstance(msg, kind):
            out.append(msg)
    return out


def work_answers(s, name: str, creds, result=None, key: str = "tmaze/job/*/work", timeout: float = 2.0) -> list:
    """A client's ask for work under `name`, as a worker asks (`creds`: its worker.loop.Credentials):
    the decoded answers of one query carrying its proofs, after a first query that brings its
    identities if the answers give new ones (a job's first answer to an identity is the identity,
    never an item)."""
    from common.wire.envelope import Request

    msgs = []
    for _ in range(2):
        msgs = decoded(s.get(key, payload=Request(name, result, auth=creds.proofs()).encode(), timeout=timeout))
        result = None  # (delivered with the first query)
        new = [m for m in msgs if m.auth is not None]
        for m in new:
            creds.learn(m.job, None, m.auth)
        if not new:
            break
    return msgs


@contextmanager
def attacking(attack, port: int, counts: dict):
    """`attack(port, stop, counts)` on its own thread for the block, stopped and joined after it."""
    stop = threading.Event()
    t = threading.Thread(target=attack, args=(port, stop, counts), daemon=True)
    t.start()
    try:
        yield stop
    finally:
        stop.set()
        t.join(30)


def reference_run(run: list[str], name: str = "reference"):
    """A module's fixture called `name`: the directory of `run` with one local worker, nothing done to it."""

    @pytest.fixture(scope="module", name=name)
    def reference(tmp_path_factory):
        return undisturbed_run(tmp_path_factory.mktemp(name), run)[0]

    return reference


def undisturbed_run(tmp: Path, run: list[str]) -> tuple[Path, dict]:
    """A run with one local worker, nothing done to it: (run directory, summary)."""
    ps = Procs(tmp)
    try:
        c = ps.coordinator(tmp / "runs", *run, "--workers", "1")
        assert c.wait() == 0, c.stderr()
        summary = json.loads(c.all_lines[-1])["summary"]
    finally:
        ps.close()
    return Path(summary["run_dir"]), summary


def generation_of(line: str) -> int | None:
    try:
        obj = json.loads(line)
    except ValueError:
        return None
    return obj.get("generation") if isinstance(obj, dict) else None


def run_outcome(run_dir: Path) -> tuple[str, dict]:
    """history.csv text and the arrays of every best genome (what must be identical)."""
    run_dir = Path(run_dir)
    hist = (run_dir / "history.csv").read_text()
    best = {}
    for f in sorted((run_dir / "best").glob("gen_*.npz")):
        with np.load(f) as z:
            best[f.name] = {k: z[k].copy() for k in z.files}
    return hist, best


def assert_same_run(a: Path, b: Path):
    ha, ba = run_outcome(a)
    hb, bb = run_outcome(b)
    assert ha == hb, f"history differs:\n{ha}\n---\n{hb}"
    assert ba.keys() == bb.keys()
    for name in ba:
        for k in ba[name]:
            assert np.array_equal(ba[name][k], bb[name][k]), f"{name}:{k} differs"


def images_loaded_in_chromium(page: Path, tmp: Path) -> tuple[int, int]:
    """(images loaded, images) of an HTML page opened in headless Chromium (tests/run installs it)."""
    import re
    import shutil

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "chromium is needed for this test (tests/run installs the Debian package)"
    probe = Path(tmp) / "probe.html"
    script = ("<script>window.addEventListener('load', function () {var ok = 0, imgs = document.images;"
              "for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 100) ok++; }"
              "document.title = 'loaded ' + ok + ' of ' + imgs.length;});</script>")
    probe.write_text(Path(page).read_text().replace("</body>", script + "</body>"))
    out = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                          "--disable-background-networking", "--disable-component-update", "--disable-sync",
                          f"--user-data-dir={Path(tmp) / 'profile'}", "--virtual-time-budget=5000", "--dump-dom",
                          probe.as_uri()], capture_output=True, text=True, timeout=120)
    m = re.search(r"<title>loaded (\d+) of (\d+)</title>", out.stdout)
    assert m, f"chromium did not run the probe: {out.stderr[-2000:]}"
    screenshot_in_chromium(page, Path(tmp) / f"{Path(page).stem}.png", chromium, tmp)
    return int(m.group(1)), int(m.group(2))


def screenshot_in_chromium(page: Path, png: Path, chromium: str, tmp: Path, width: int = 1280, height: int = 4000):
    """A screenshot of `page` as headless Chromium draws it, for a reviewer to look at (the
    tests that load a page keep one under their temporary directory)."""
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--hide-scrollbars", f"--user-data-dir={Path(tmp) / 'profile-shot'}", f"--window-size={width},{height}",
                    "--virtual-time-budget=5000", f"--screenshot={png}", Path(page).resolve().as_uri()],
                   capture_output=True, text=True, timeout=120)
    assert png.is_file() and png.stat().st_size > 10_000, f"no screenshot of {page}"
    return png


def reference_maze(maze, left: int, right: int) -> dict:
    """tests/reference.py's arguments for an episode in `maze` (a Maze; None: the reference's own
    built-in maze) with token L at `left` and R at `right` (0: absent)."""
    if maze is None:
        return {}
    return {"grid": maze.grid.tolist(), "start": tuple(maze.start), "left_ends": maze.left_end,
            "right_ends": maze.right_end, "L_cells": set(maze.token_cells("L", left)),
            "R_cells": set(maze.token_cells("R", right))}


def flood(port: int, clients: int, stop: threading.Event, counts: dict, sessions: int = 4) -> None:
    """`clients` threads asking every job for work without pause and without proofs, so that every
    ask is a brand-new identity (issue 36's flood), over `sessions` Zenoh client sessions; counts
    the asks, the answers and the items they were given."""
    import zenoh

    from common.wire.envelope import Item, Request
    from common.wire.zconfig import make_config

    counts.update(asks=0, answers=0, items=0)
    lock = threading.Lock()

    def client(s, k):
        ask = Request(f"flood-{k}", wait=False).encode()
        while not stop.is_set():
            msgs = decoded(s.get("tmaze/job/*/work", payload=ask, timeout=2))
            with lock:
                counts["asks"] += 1
                counts["answers"] += len(msgs)
                counts["items"] += sum(isinstance(m, Item) for m in msgs)

    opened = [zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
              for _ in range(max(1, min(sessions, clients)))]
    try:
        threads = [threading.Thread(target=client, args=(opened[k % len(opened)], k), daemon=True)
                   for k in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for s in opened:
            s.close()


def job_id(port, seconds=60.0) -> str:
    """The real job's id, from its status answer (retried: the job may not be declared yet)."""
    from common.wire.status import JobStatus

    end, pause = time.monotonic() + seconds, 0.05
    with client_session(port) as s:
        while time.monotonic() < end:
            for r in s.get("tmaze/job/*/status", timeout=2):
                if r.ok is not None:
                    return JobStatus.decode(r.ok.payload.to_bytes()).job
            time.sleep(pause)
            pause = min(1.0, pause * 2)
    raise AssertionError("the job never answered its status")


class Rogue:
    """A client with a queryable on every job key that answers every work query at once, in the
    real job's place (issues 20 and 36).  `mode`: "nowork", "garbage", "bogus" (small items a
    worker can compute, of the real job's id and of a made-up job), "costly" (items of about
    2 x 10^9 agent-steps, past what an item may ask for: 67 genomes to breed, 1000 trials a task
    of t_max 10,000) or "heavy" (items as costly as an item may
    be: one genome that never moves, 1000 trials a task of t_max 10,000, 3 x 10^7 agent-steps).  Queries are
    taken from the queryable's channel on its own thread (never in a zenoh callback), each
    handled in `with`.  Set `job` to the real job's id (`job_id`) for it to answer."""

    def __init__(self, port: int, mode: str):
        from common.model.params import ModelParams
        from common.wire.envelope import Credential, Item, NoWork
        from common.wire.tmaze import DrawnArrangements, GAPayload, OffspringPayload

        self.port, self.job, self.mode = port, None, mode  # the real job's id: set once known
        self.counts = {"queries": 0, "answers": 0, "results": 0, "refused": 0, "fake_job_results": 0}
        self.rng = np.random.default_rng(7)
        self.leases: set[bytes] = set()
        self.fake = "rogue-job-1"
        self.garbage: dict[str, list[bytes]] = {}
        self.stopped = False
        arr = {"task1": np.arange(1, 4), "task2": np.arange(1, 3), "task3": np.ones((1, 2), int)}
        self.kind = "ga"
        if mode == "costly":  # 67 genomes bred from parents it names (a message of 200 bytes)
            self.kind = OffspringPayload.kind
            self.body = OffspringPayload(bytes(32), 1, 7, 1, 0.1, 0, 67, bytes(32), DrawnArrangements(7, 1, 0, 1000),
                                         ModelParams(t_max=10_000)).encode()
        elif mode == "heavy":
            self.body = GAPayload(np.zeros((1, 360)), DrawnArrangements(7, 1, 0, 1000), ModelParams(t_max=10_000)).encode()
        else:
            self.body = GAPayload(self.rng.uniform(-1, 1, (4, 360)), arr, ModelParams()).encode()
        self._Item, self._NoWork, self._Credential = Item, NoWork, Credential
        self.session = client_session(port)
        self.queryable = self.session.declare_queryable("tmaze/job/**")
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self._wait_live()

    def _wait_live(self, seconds=30.0) -> None:
        """A just-declared queryable may miss the first queries: ask a key only the rogue
        answers until it does (with back-off)."""
        end, pause = time.monotonic() + seconds, 0.02
        with client_session(self.port) as probe:
            while time.monotonic() < end:
                if any(r.ok is not None for r in probe.get("tmaze/job/probe/work", timeout=1)):
                    return
                time.sleep(pause)
                pause = min(0.5, pause * 2)
        raise AssertionError("the rogue's queryable never answered")

    def _garbage(self, job: str) -> list[bytes]:
        """Envelopes holding garbage (a random credential, an item body of random bytes) and bytes
        that are no message."""
        cred = self._Credential(1, bytes(self.rng.integers(0, 256, 16, dtype=np.uint8)))
        junk = bytes(self.rng.integers(0, 256, 64, dtype=np.uint8))
        return [self._NoWork(job, retry_ms=0, auth=cred).encode(), junk[:40],
                self._Item(job, 1, 1, bytes(16), "ga", junk, auth=cred).encode()]

    def _item(self, job: str) -> bytes:
        lease = bytes(self.rng.integers(0, 256, 16, dtype=np.uint8))
        self.leases.add(lease)
        return self._Item(job, int(self.rng.integers(1, 2**40)), 1, lease, self.kind, self.body).encode()

    def _run(self) -> None:
        from common.wire.envelope import Request

        k = 0
        while not self.stopped:
            try:
                q = self.queryable.recv()
            except Exception:  # undeclared: the test is over
                return
            with q:
                if self.stopped:
                    break
                key = str(q.key_expr)
                if key == "tmaze/job/probe/work":
                    q.reply(key, b"here")
                    continue
                if not key.endswith("/work") or self.job is None:
                    continue
                self.counts["queries"] += 1
                target = key.split("/")[2]  # "*" on an idle poll
                job = self.job if target in ("*", self.job) else target
                at = f"tmaze/job/{job}/work"
                k += 1
                # answer first (to win the race with the real job), look at the request after
                if self.mode == "nowork":
                    q.reply(at, self._NoWork(job, retry_ms=60_000).encode())
                elif self.mode == "garbage":
                    for reply in self.garbage.get(job) or self.garbage.setdefault(job, self._garbage(job)):
                        q.reply(at, reply)
                    q.reply_err("garbage error")
                else:  # bogus, costly, heavy: items of the real job (leases it never gave) and of a made-up job
                    if target == "*":
                        first, second = (self.job, self.fake) if k % 2 else (self.fake, self.job)
                        q.reply(f"tmaze/job/{first}/work", self._item(first))
                        q.reply(f"tmaze/job/{second}/work", self._item(second))
                    else:
                        q.reply(at, self._item(job))
                self.counts["answers"] += 1
                try:
                    req = Request.decode(q.payload.to_bytes())
                except Exception:
                    req = None
                if req is not None and req.result is not None and req.result.lease in self.leases:
                    computed = req.result.kind == "ok"
                    self.counts["results"] += computed  # a worker computed one of ours
                    self.counts["refused"] += not computed  # its error result: refused at its decode
                    self.counts["fake_job_results"] += computed and req.result.job == self.fake

    def close(self) -> None:
        self.stopped = True
        with client_session(self.port) as probe:  # wakes the thread up if it waits for a query
            list(probe.get("tmaze/job/probe/work", timeout=1))
        self.thread.join(10)
        assert not self.thread.is_alive()
        self.queryable.undeclare()
        self.session.close()
