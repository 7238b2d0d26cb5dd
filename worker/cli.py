"""`worker`: evaluation processes, each computing on its threads, serving every job on the Zenoh network."""
from __future__ import annotations

import argparse
import ctypes
import functools
import logging
import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass

import zenoh

from common.exit import entry_point
from common.ops import LOG_LEVELS, MAX_PROCESSES
from common.settings import SettingsError, add_flags, check, from_flags, setting
from common.wire.envelope import LOCAL_IDENTITIES_ENV, LocalIdentity, ProtocolError
from common.wire.jobkey import key_file_error, read_key
from common.wire.keys import check_ns
from common.wire.zconfig import ZenohConfigError, ZenohFlags, add_zenoh_args, endpoints

from .loop import NO_JOB_WARN_S, NoJobWatch, OverBudget, serve

MAX_PID = 2**22  # Linux's pid_max limit
GIVE_UP_S = 600.0  # a worker that reaches no router in this long stops (a mistyped endpoint ends)
GAVE_UP = 4  # a compute process's exit code when it reached no router: the worker stops, it does not restart it


@dataclass(frozen=True)
class WorkerSettings:
    """The worker's settings: every flag of `worker` but the Zenoh connection's (common/wire/zconfig.py)."""

    jobs: int = setting(1, "evaluation processes to run", lo=1, hi=MAX_PROCESSES, short="-j")
    threads: int | None = setting(None, "compute threads per process: each item is cut and shared among them (the "
                                  "kernel runs without the GIL)", lo=1, hi=MAX_PROCESSES, shown="the cores over the processes")
    warn_after: float = setting(NO_JOB_WARN_S, "warn every WARN_AFTER seconds while no job answers, e.g. when the "
                                "router cannot be reached or refuses us (0: never)", lo=0.0, hi=86_400.0)
    give_up_after: float = setting(GIVE_UP_S, "stop when no router is reached in GIVE_UP_AFTER seconds from the "
                                   "start (0: keep trying, for workers started long before their router)",
                                   lo=0.0, hi=86_400.0 * 365)
    parent_pid: int | None = setting(None, "stop when this process is gone (set by a coordinator for its local "
                                     "workers)", lo=1, hi=MAX_PID)
    max_items: int | None = setting(None, "stop after this many items (tests)", lo=1, hi=2**62, hidden=True)
    key: str | None = setting(None, "a job's worker key file (RUN_DIR/worker.key): serve only that job (or study), "
                              "trusted as one of its own", check=key_file_error)
    log_level: str = setting("INFO", "what the worker logs", choices=LOG_LEVELS)

    def __post_init__(self):
        check(self)


def compute_threads(settings: WorkerSettings) -> int:
    """Compute threads per process of `settings`: as given, or the machine's cores shared among
    the processes."""
    return settings.threads or max(1, (os.cpu_count() or 1) // settings.jobs)


@dataclass(frozen=True)
class WorkerCommand:
    """`worker`'s arguments, checked."""

    settings: WorkerSettings
    zenoh: ZenohFlags  # where it connects (default: DEFAULT_CONNECT) and its namespace


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="worker", description=__doc__)
    add_flags(p, WorkerSettings)
    add_zenoh_args(p, default_mode="client")
    return p


def parse(argv=None) -> WorkerCommand:
    """The worker's arguments, every one checked: bad input ends here with argparse's usage line
    and one error line, exit 2."""

    p = parser()
    args = p.parse_args(argv)
    try:
        settings = from_flags(WorkerSettings, args)
    except SettingsError as exc:
        p.error(str(exc))
    flags = ZenohFlags.of(args).connecting_by_default()
    try:
        check_ns(flags.namespace)
        flags.config()  # fail early on a bad configuration
    except (ValueError, ZenohConfigError) as exc:
        p.error(str(exc))
    return WorkerCommand(settings, flags)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> None:
    """End this compute process as soon as the worker process that started it (`parent`) is
    gone, however it went (SIGKILL included): the kernel sends us SIGKILL when it dies (Linux's
    PR_SET_PDEATHSIG; the worker starts every process from its main thread), and a thread
    checks our parent every second where that is not available."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # gone already, before the line above took effect
        os._exit(0)

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _child(cmd: WorkerCommand, index: int, spawned: bool = True, parent: int | None = None,
           identity=None) -> None:
    s, ns = cmd.settings, cmd.zenoh.namespace
    if parent is not None:
        _die_with_parent(parent)
    logging.basicConfig(level=s.log_level, format=f"%(asctime)s worker[{index}] %(levelname)s %(message)s")
    stop = threading.Event()
    # until the session is open there is nothing to tidy: SIGTERM (and Ctrl-C, when we are the
    # worker's only process) end us at once, even while zenoh.open blocks waiting for a router
    # (a Python handler would not run until it returns)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN if spawned else signal.SIG_DFL)  # a parent stops us with SIGTERM

    from common.compute import prepare  # (here, not at the top: the kernel and numba load in the compute processes)
    from common.model.warmup import warm_kernel

    warm_kernel()
    worker_id = f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    cfg = cmd.zenoh.config(give_up_s=s.give_up_after)
    # zenoh.open blocks until a router accepts us (for give_up_after seconds): warn meanwhile
    where = endpoints(cfg, "client")
    watch = NoJobWatch(where, s.warn_after, ns).start()
    try:
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            logging.getLogger("worker").debug("zenoh: %s", exc)
            logging.getLogger("worker").error("no router reached at %s in %g s; stopping (--give-up-after 0 keeps "
                                              "trying)", ", ".join(where) or "the configured endpoints",
                                              s.give_up_after)
            raise SystemExit(GAVE_UP) from None
        with session:
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
            if not spawned:
                signal.signal(signal.SIGINT, signal.default_int_handler)
            logging.getLogger("worker").info("worker %s serving namespace %s", worker_id, ns)
            try:
                threads = compute_threads(s)
                serve(session, ns, worker_id, functools.partial(prepare, threads=threads), stop,
                      s.max_items, watch, identities=[identity] if identity is not None else [], threads=threads,
                      job_key=None if s.key is None else read_key(s.key))
            except OverBudget:
                logging.getLogger("worker").error("an item ran over its time budget; this process exits so that "
                                                  "a fresh one takes over (the kernel cannot be interrupted)")
                os._exit(3)
    finally:
        watch.stop()


def _alive(pid: int) -> bool:
    """Whether our parent is still `pid` (a dead parent leaves us to init or a subreaper)."""
    return os.getppid() == pid


def main(argv=None) -> int:
    cmd = parse(argv)
    s = cmd.settings
    # the identities the coordinator that started us gave its workers, one per process: taken
    # out of the environment, so that nothing this process starts inherits them
    local = os.environ.pop(LOCAL_IDENTITIES_ENV, None)
    try:
        identities = LocalIdentity.decode_all(local) if local else []
    except ProtocolError as exc:
        print(f"worker: ignoring the identities given at start ({exc})", file=sys.stderr)
        identities = []

    def own(i: int):
        return identities[i] if i < len(identities) else None

    if s.jobs == 1 and not s.parent_pid:
        try:
            _child(cmd, 0, spawned=False, identity=own(0))
        except KeyboardInterrupt:
            pass
        except SystemExit as exc:
            return 1 if exc.code == GAVE_UP else exc.code
        return 0
    from common.model.warmup import warm_kernel

    warm_kernel()  # compile once into numba's on-disk cache, so that the processes only load it
    ctx = mp.get_context("spawn")
    stopping = threading.Event()

    def stop(*_):
        stopping.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    procs = {}
    code = 0
    for i in range(s.jobs):
        procs[i] = ctx.Process(target=_child, args=(cmd, i, True, os.getpid(), own(i)), daemon=False)
        procs[i].start()
    try:
        while not stopping.is_set():
            for i, p in list(procs.items()):
                if not p.is_alive() and not stopping.is_set():
                    if p.exitcode == GAVE_UP:
                        stopping.set()
                        code = 1
                        break
                    if s.max_items is not None and p.exitcode == 0:
                        del procs[i]
                        continue
                    print(f"worker: process {i} exited ({p.exitcode}); restarting", file=sys.stderr)
                    procs[i] = ctx.Process(target=_child, args=(cmd, i, True, os.getpid(), own(i)))
                    procs[i].start()
            if not procs or stopping.is_set():
                break
            if s.parent_pid and not _alive(s.parent_pid):
                print("worker: the coordinator that started us is gone; stopping", file=sys.stderr)
                break
            stopping.wait(0.5)
    finally:
        for p in procs.values():
            if p.is_alive():
                p.terminate()
        deadline = time.time() + 5
        for p in procs.values():
            p.join(max(0.1, deadline - time.time()))
            if p.is_alive():
                p.kill()
    return code


entry = entry_point(main, "worker")


if __name__ == "__main__":
    entry()
