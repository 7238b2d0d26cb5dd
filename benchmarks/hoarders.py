"""Hoarders present from a run's first second (issue 27): the wall time of a run with N identities
that take items and never answer, asking before any honest worker exists, against the same run
undisturbed; both timed from the coordinator's start, histories compared.

    python benchmarks/hoarders.py [--hoarders 5 40] [--population 300] [--generations 20]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import mkdtemp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' own reply reader (as benchmarks/latency.py does)

import zenoh  # noqa: E402

from common.wire.envelope import Request  # noqa: E402
from common.wire.zconfig import free_port, make_config  # noqa: E402
from helpers import decoded  # noqa: E402
from worker.loop import Credentials  # noqa: E402


def hoard(port: int, n: int, stop: threading.Event, counts: dict) -> None:
    """`n` identities asking for items as fast as they are answered, never answering one."""
    creds = [Credentials() for _ in range(n)]  # each keeps the identity it was given, as a worker does
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        while not stop.is_set():
            for k in range(n):
                ask = Request(f"hoarder-{k}", wait=False, auth=creds[k].proofs()).encode()
                for msg in decoded(s.get("tmaze/job/*/work", payload=ask, timeout=2)):
                    if msg.auth is not None:
                        creds[k].learn(msg.job, None, msg.auth)
                    counts["items"] += type(msg).__name__ == "Item"
            time.sleep(0.02)


def timed(out: Path, run: list[str], hoarders: int) -> tuple[float, int, str]:
    """(seconds from the coordinator's start to its end, items the hoarders took, history)."""
    port = free_port()
    t0 = time.monotonic()
    c = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--out", str(out), "--quiet", *run,
                          "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT)
    stop, counts = threading.Event(), {"items": 0}
    t = threading.Thread(target=hoard, args=(port, hoarders, stop, counts), daemon=True)
    workers = []
    try:
        if hoarders:
            t.start()
            end = time.monotonic() + 60
            while counts["items"] < hoarders and time.monotonic() < end:  # every hoarder holds an item first
                time.sleep(0.05)
        workers = [subprocess.Popen([sys.executable, "-m", "worker", "--connect", f"tcp/127.0.0.1:{port}",
                                     "--jobs", "1", "--log-level", "WARNING"], cwd=ROOT) for _ in range(2)]
        c.wait(1800)
        wall = time.monotonic() - t0
    finally:
        stop.set()
        for w in workers:
            w.terminate()
        for w in workers:
            w.wait(10)
        if c.poll() is None:
            c.kill()
    return wall, counts["items"], next(out.glob("*/history.csv")).read_text()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hoarders", type=int, nargs="+", default=[5, 40])
    ap.add_argument("--population", type=int, default=300)
    ap.add_argument("--generations", type=int, default=20)
    a = ap.parse_args()
    run = ["--name", "hb", "--seed", "24", "--population", str(a.population), "--generations", str(a.generations)]
    tmp = Path(mkdtemp())
    plain, _, history = timed(tmp / "plain", run, 0)
    print(f"undisturbed: {plain:.1f} s (2 workers, {a.population} genomes x {a.generations} generations)")
    rows = {"undisturbed_s": round(plain, 2)}
    for n in a.hoarders:
        wall, items, h = timed(tmp / f"h{n}", run, n)
        same = "identical" if h == history else "DIFFERENT"
        print(f"{n} hoarders from the first second: {wall:.1f} s ({wall / plain:.2f} x), "
              f"{items} items taken by them, history {same}")
        rows[f"hoarders_{n}_s"] = round(wall, 2)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
