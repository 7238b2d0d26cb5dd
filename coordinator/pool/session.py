"""How a job reaches its workers: its own Zenoh session (by default a router on a free loopback
port), a PoolServer on it and, by default, one local worker process per core.  Nothing here
changes results."""
from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common.ops import Call, StillWaiting
from common.wire.jobkey import KeyFileError, key_at, read_key
from common.wire.keys import DEFAULT_NS, check_ns
from common.wire.zconfig import ZenohFlags, free_port, make_config

from .local import start_workers, stop_workers
from .policy import ItemPolicy
from .queue import WorkQueue
from .server import PoolError, PoolServer
from .settings import PoolSettings

log = logging.getLogger("coordinator")


@dataclass(frozen=True)
class Transport:
    """PoolSettings plus the Zenoh connection flags shared by every command (common/wire/zconfig.py:
    no --listen, --connect or file: a router on a free loopback port)."""

    pool: PoolSettings = field(default_factory=PoolSettings)
    zenoh: ZenohFlags = field(default_factory=ZenohFlags)

    @classmethod
    def from_args(cls, args, pool: PoolSettings) -> "Transport":
        tr = cls(pool, ZenohFlags.of(args))
        check_ns(tr.namespace)
        return tr

    @property
    def namespace(self) -> str:
        return self.zenoh.namespace

    def session_config(self) -> tuple[zenoh.Config, list[str]]:
        """The job's Zenoh config and the endpoints local workers should connect to."""
        z = self.zenoh
        listen, connect, mode = list(z.listen), list(z.connect), z.mode
        if not listen and not connect and not z.zenoh_config:
            listen = [f"tcp/127.0.0.1:{free_port()}"]
        if mode is None and not (z.zenoh_config and not listen and not connect):
            mode = "client" if connect and not listen else "router"  # else: the file decides
        cfg = make_config(mode=mode, listen=listen, connect=connect, config_file=z.zenoh_config)
        worker_eps = connect if connect else [ep.replace("0.0.0.0", "127.0.0.1") for ep in listen]
        return cfg, worker_eps


def _open(cfg: zenoh.Config) -> zenoh.Session:
    """zenoh.open on a helper thread: it may wait for ever for an absent router, and a signal
    (Ctrl-C, SIGTERM) must still stop the command meanwhile."""
    call = Call(lambda: zenoh.open(cfg), "zenoh-open")
    while not call.wait(0.2):  # signal handlers run between these waits
        pass
    return call.result()


def worker_command(endpoints: list[str], key_file, ns: str) -> str:
    """The command that adds a machine's cores to a job: its endpoints and its worker key."""
    eps = " ".join(f"--connect {e}" for e in endpoints) or "--connect ENDPOINT"
    return f"worker {eps} --key {key_file}" + ("" if ns == DEFAULT_NS else f" --namespace {ns}")


@contextmanager
def open_pool(transport: Transport, job: str, events=None, log_path=None, describe=None, key_file=None):
    """A Zenoh session, a PoolServer for `job` and the local workers; all closed on exit.
    `log_path` (the local workers' log) may be a function, called once the session is open:
    a client can then create its files only after start-up has succeeded.  `describe()` is what
    the job tells `coordinator status` (PoolServer.describe).  The job's worker key is the
    pool settings' `key` file, else `key_file` (a path, or a function called after `log_path`),
    made there if missing; none without either (PoolServer, `key`)."""
    zcfg, worker_eps = transport.session_config()
    where = ", ".join(transport.zenoh.connect) or "the configured endpoints"
    unopened = StillWaiting(  # zenoh.open waits for ever for a router that refuses or is absent
        lambda _: log.warning("still waiting to reach the Zenoh network at %s (check endpoints, TLS, credentials)",
                              where), 10.0).start("zenoh-unopened")
    try:
        session = _open(zcfg)
    except PoolError:
        raise
    except Exception as exc:  # e.g. --listen on a port in use
        raise PoolError(f"cannot open the Zenoh session: {exc}") from None
    finally:
        unopened.stop()
    with session:
        if callable(log_path):
            log_path = log_path()
        key_path = transport.pool.key or (key_file() if callable(key_file) else key_file)
        try:
            key = None if key_path is None else (read_key(key_path) if transport.pool.key else key_at(key_path))
        except (OSError, KeyFileError) as exc:
            raise PoolError(f"the job's worker key: {exc}") from None
        queue = WorkQueue(job, ItemPolicy.of(transport.pool), events=events)
        server = PoolServer(session, transport.namespace, queue, describe=describe, key=key)
        procs = None
        n_local, threads = transport.pool.local_layout()
        try:
            procs = start_workers(n_local, worker_eps, transport.namespace, transport.zenoh.zenoh_config, log_path=log_path,
                                  identities=server.local_identities(n_local), threads=threads,
                                  key_file=None if key is None else Path(key_path).resolve())
            server.started_local(n_local if procs is not None else 0)
            if events:
                events("pool", job=job, local_workers=n_local, endpoints=worker_eps,
                       **({} if key is None else {"worker_key": str(key_path),
                                                  "worker_command": worker_command(worker_eps, key_path,
                                                                                   transport.namespace)}))
            yield server
        finally:
            server.close()  # parked requests get "no work" first, so workers stop at once
            stop_workers(procs)
