"""Hoarders present from a run's first second (issue 27): the wall time of a run with N identities
that take items and never answer, asking before any honest worker exists, against the same run
undisturbed; both timed from the coordinator's start, histories compared.  With `--at resume`
the same for a resume: a run stopped halfway (on 2 local workers) is resumed, copied for every
case, with the hoarders asking before its workers.  `--rotating`: every other ask of a hoarder is
under a new identity.

    python benchmarks/hoarders.py [--hoarders 5 40] [--population 300] [--generations 20]
                                  [--at start resume] [--rotating]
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
from run_rate import halfway, run_or_resume, with_workers_by_hand  # noqa: E402
from worker.loop import Credentials  # noqa: E402


def hoard(port: int, n: int, stop: threading.Event, counts: dict, rotating: bool = False) -> None:
    """`n` identities asking for items as fast as they are answered, never answering one (with
    `rotating`, every other ask under a new identity)."""
    creds = [Credentials() for _ in range(n)]  # each keeps the identity it was given, as a worker does
    asked = 0
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        while not stop.is_set():
            for k in range(n):
                fresh = rotating and asked % 2 == 0
                asked += 1
                ask = Request(f"hoarder-{k}", wait=False, auth=[] if fresh else creds[k].proofs()).encode()
                for msg in decoded(s.get("tmaze/job/*/work", payload=ask, timeout=2)):
                    if msg.auth is not None and not fresh:
                        creds[k].learn(msg.job, None, msg.auth)
                    counts["items"] += type(msg).__name__ == "Item"
            time.sleep(0.02)


def timed(out: Path, run: list[str], hoarders: int, resume: Path | None = None,
          rotating: bool = False) -> tuple[float, int, str]:
    """(seconds from the coordinator's start to its end, items the hoarders took, history): a
    run, or the resume of a copy of `resume`."""
    port = free_port()
    what = run_or_resume(out, run, resume)
    t0 = time.monotonic()
    c = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--quiet", *what,
                          "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT)
    stop, counts = threading.Event(), {"items": 0}
    t = threading.Thread(target=hoard, args=(port, hoarders, stop, counts, rotating), daemon=True)
    try:
        if hoarders:
            t.start()
            end = time.monotonic() + 60
            # every hoarder that keeps its identity holds an item first (an ask under a new identity is
            # given the identity, no item)
            while counts["items"] < ((hoarders + 1) // 2 if rotating else hoarders) and time.monotonic() < end:
                time.sleep(0.05)
        with_workers_by_hand(c, port, 2, "--jobs", "1")
        wall = time.monotonic() - t0
    finally:
        stop.set()
    return wall, counts["items"], next(out.glob("*/history.csv")).read_text()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hoarders", type=int, nargs="+", default=[5, 40])
    ap.add_argument("--population", type=int, default=300)
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--at", nargs="+", choices=["start", "resume"], default=["start", "resume"])
    ap.add_argument("--rotating", action="store_true", help="every other ask of a hoarder under a new identity")
    a = ap.parse_args()
    run = ["--name", "hb", "--seed", "24", "--population", str(a.population), "--generations", str(a.generations)]
    tmp = Path(mkdtemp())
    rows = {}
    kind = "rotating identities" if a.rotating else "each keeping its identity"
    for at in a.at:
        resume = halfway(tmp / "half", run, a.generations) if at == "resume" else None
        (tmp / f"{at}-plain").mkdir()
        plain, _, history = timed(tmp / f"{at}-plain", run, 0, resume)
        print(f"{at}, undisturbed: {plain:.1f} s (2 workers, {a.population} genomes x {a.generations} generations)")
        rows[f"{at}_undisturbed_s"] = round(plain, 2)
        for n in a.hoarders:
            (tmp / f"{at}-h{n}").mkdir()
            wall, items, h = timed(tmp / f"{at}-h{n}", run, n, resume, a.rotating)
            same = "identical" if h == history else "DIFFERENT"
            print(f"{at}, {n} hoarders ({kind}) before any worker: {wall:.1f} s ({wall / plain:.2f} x), "
                  f"{items} items taken by them, history {same}")
            rows[f"{at}_hoarders_{n}_s"] = round(wall, 2)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
