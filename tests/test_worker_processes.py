"""A worker's compute processes die with it, however it dies (issue 20, item 8)."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from helpers import free_port, generation_of

LONG = ["--name", "wp", "--seed", "2", "--population", "120", "--generations", "100000"]


def children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid:
            out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"  # a zombie has exited


def test_compute_processes_die_with_a_killed_worker(procs, tmp_path):
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *LONG, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    w = procs.worker(port, 2)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)  # the worker's processes compute
    end = time.time() + 60
    while time.time() < end and len(kids := children(w.p.pid)) < 2:
        time.sleep(0.2)
    assert len(kids) >= 2, kids
    os.kill(w.p.pid, signal.SIGKILL)  # the worker process alone, not its process group
    w.p.wait(10)
    end = time.time() + 5
    while time.time() < end and any(alive(k) for k in kids):
        time.sleep(0.1)
    survivors = [k for k in kids if alive(k)]
    assert not survivors, f"compute processes {survivors} outlived their worker"
    c.stop()
