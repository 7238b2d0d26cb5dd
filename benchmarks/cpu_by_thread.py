"""Where the CPU of a run goes, per process and per thread (from /proc), against its wall time.

    python benchmarks/cpu_by_thread.py [--workers 2] [--generations 40] [--out DIR] [-- RUN FLAGS]
    python benchmarks/cpu_by_thread.py --generations 300 -- --t-max 5     # the fixed cost of a generation

Starts `coordinator run` (1000 genomes, its local workers) and samples the CPU time of every
thread of the coordinator and of each of its descendants every 0.2 s.  What is counted is the
CPU from the end of generation 2 (the processes started, the kernel loaded, the pool warm) to
the last sample, as `benchmarks/throughput.py` counts generations 2-40.  It prints, per
process kind (coordinator, worker supervisor, worker), the CPU seconds of each thread name
(zenoh's runtimes are named app/acc/tx/rx/net; numba's and Python's threads by their process
name) and of the threads that had ended by the last sample (a worker computes each item on a
short-lived helper thread), as a share of the run's wall time.  Linux only.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from common.model.maze import BUILTIN_MAZE  # the maze docs/PERFORMANCE.md's figures are measured in

ROOT = Path(__file__).resolve().parent.parent
TICK = os.sysconf("SC_CLK_TCK")


def _stat(path: str) -> tuple[str, float] | None:
    try:
        with open(path) as fh:
            text = fh.read()
    except OSError:
        return None
    name = text[text.index("(") + 1:text.rindex(")")]
    fields = text[text.rindex(")") + 2:].split()
    return name, (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def _children(pid: int) -> list[int]:
    out = []
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{t}/children") as fh:
                out += [int(c) for c in fh.read().split()]
        except OSError:
            pass
    return out


def _kind(pid: int) -> str:
    try:
        cmd = open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
    except OSError:
        return "?"
    if "resource_tracker" in cmd:
        return "resource tracker"
    if "multiprocessing" in cmd:
        return "worker"
    if "-m worker" in cmd:
        return "worker supervisor"
    return "coordinator"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("run_flags", nargs="*", help="more flags of `coordinator run` (after --; a later --maze wins)")
    a = ap.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp())
    proc = subprocess.Popen([sys.executable, "-m", "coordinator", "run", "--generations", str(a.generations),
                             "--workers", str(a.workers), "--maze", BUILTIN_MAZE, "--out", str(out), "--quiet",
                             *a.run_flags],
                            cwd=ROOT)
    threads: dict[tuple[int, int], tuple[str, float]] = {}  # (pid, tid) -> (name, cpu)
    totals: dict[int, float] = {}
    kinds: dict[int, str] = {}
    history = out / "tmaze-1" / "history.csv"
    base: dict | None = None  # the first sample after generation 2: (threads, totals, time)
    while proc.poll() is None:
        todo = [proc.pid]
        while todo:
            pid = todo.pop()
            s = _stat(f"/proc/{pid}/stat")
            if s is None:
                continue
            totals[pid] = s[1]
            kinds.setdefault(pid, _kind(pid))
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                st = _stat(f"/proc/{pid}/task/{tid}/stat")
                if st is not None:
                    threads[(pid, int(tid))] = st
            todo += _children(pid)
        if base is None and history.exists() and len(history.read_text().splitlines()) > 2:
            base = (dict(threads), dict(totals), time.monotonic())
        time.sleep(0.2)
    if base is None:
        sys.exit("the run ended before generation 2 was sampled: give it more generations")
    wall = time.monotonic() - base[2]
    for key, (name, cpu) in list(threads.items()):
        threads[key] = (name, cpu - base[0].get(key, (name, 0.0))[1])
    for pid in totals:
        totals[pid] -= base[1].get(pid, 0.0)
    if proc.returncode != 0:
        sys.exit(f"coordinator run failed ({proc.returncode})")
    per = defaultdict(lambda: defaultdict(float))
    for (pid, _), (name, cpu) in threads.items():
        per[pid][name] += cpu
    print(f"{a.generations} generations, {a.workers} workers: {wall:.1f} s wall from the end of generation 2 to the "
          f"last sample; CPU seconds and % of that wall per thread name")
    print("| process | thread | CPU s | % of wall |")
    print("|---|---|---|---|")
    grand = 0.0
    for pid in sorted(totals, key=lambda p: (kinds[p], p)):
        seen = sum(per[pid].values())
        rows = sorted(per[pid].items(), key=lambda kv: -kv[1])
        ended = max(0.0, totals[pid] - seen)
        if ended > 0.01:
            rows.append(("(ended threads)", ended))
        for name, cpu in rows:
            if cpu >= 0.01:
                print(f"| {kinds[pid]} {pid} | {name} | {cpu:.2f} | {100 * cpu / wall:.1f} |")
        print(f"| {kinds[pid]} {pid} | **all** | {totals[pid]:.2f} | {100 * totals[pid] / wall:.1f} |")
        grand += totals[pid]
    print(f"| all processes | | {grand:.2f} | {100 * grand / wall:.1f} (of {100 * os.cpu_count()} %) |")


if __name__ == "__main__":
    main()
