"""Local worker processes for a coordinator that runs on its own (`coordinator run`)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from common.wire.envelope import LOCAL_IDENTITIES_ENV, LocalIdentity


def start_workers(n: int, connect: list[str], ns: str, zenoh_config: str | None = None,
                  log_path: Path | None = None, identities: list[LocalIdentity] | None = None,
                  threads: int = 1, key_file: Path | None = None) -> subprocess.Popen | None:
    """`worker --jobs n --threads threads` connected to `connect`, in its own process group;
    None if n == 0.  `identities` (the job's, one per process) reach it in its environment,
    which only this user can read (LOCAL_IDENTITIES_ENV, worker/cli.py).  With the job's
    `key_file` the workers serve that job alone (`worker --key`): a rogue answering their polls
    gets none of their time."""
    if n <= 0:
        return None
    env = dict(os.environ)
    if identities:
        env[LOCAL_IDENTITIES_ENV] = LocalIdentity.encode_all(identities)
    cmd = [sys.executable, "-m", "worker", "--jobs", str(n), "--threads", str(threads), "--namespace", ns,
           "--log-level", "WARNING",
           "--parent-pid", str(os.getpid())]
    for ep in connect:
        cmd += ["--connect", ep]
    if zenoh_config:
        cmd += ["--zenoh-config", str(zenoh_config)]
    if key_file is not None:
        cmd += ["--key", str(key_file)]
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL
    try:
        return subprocess.Popen(cmd, stdout=out, stderr=out, stdin=subprocess.DEVNULL, start_new_session=True,
                                cwd=str(Path(__file__).resolve().parent.parent), env=env)
    finally:
        if log_path:
            out.close()


def stop_workers(proc: subprocess.Popen | None, timeout: float = 2.0) -> None:
    """Stop the worker group: SIGTERM, then SIGKILL."""
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()
