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
