"""The one place that builds a Zenoh configuration from a user's file and command-line flags.

Order (later wins): zenoh's defaults, then the user's JSON5 file (`--zenoh-config`), then the
command's own flags (`--mode`, `--listen`, `--connect`).  Multicast scouting is switched off
unless the user's file sets it (every endpoint is explicit); shared memory is switched off
unless a file is given (it has been seen to drop queries when all cores are busy).  A session
keeps retrying to reach its endpoints at start-up, so workers may be started before the
coordinator and survive a router restart, unless it is given `give_up_s`: then it fails once
that long has passed without reaching one (zenoh's own `connect/timeout_ms` and
`exit_on_failure`, which a user's file may set instead).
"""
from __future__ import annotations

import argparse
import json
import socket
from dataclasses import dataclass, replace
from pathlib import Path

import zenoh

from .keys import DEFAULT_NS

MODES = ("peer", "client", "router")
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # a client's router when it names no endpoint (`worker`, `status`)


class ZenohConfigError(ValueError):
    pass


def _file_sets(cfg: zenoh.Config, key: str) -> bool:
    try:
        return json.loads(cfg.get_json(key)) is not None
    except Exception:
        return False


def make_config(mode: str | None = None, listen=(), connect=(), config_file: str | Path | None = None,
                give_up_s: float | None = None) -> zenoh.Config:
    """A zenoh.Config: the file's settings overridden by the given flags.  `give_up_s` (> 0):
    opening the session fails when no endpoint is reached in that time (else it waits for ever)."""
    if config_file:
        p = Path(config_file)
        if not p.is_file():
            raise ZenohConfigError(f"Zenoh config file {p} does not exist")
        try:
            cfg = zenoh.Config.from_file(str(p))
        except Exception as exc:
            raise ZenohConfigError(f"cannot read Zenoh config {p}: {exc}") from None
    else:
        cfg = zenoh.Config()
    try:
        if mode:
            if mode not in MODES:
                raise ZenohConfigError(f"unknown Zenoh mode {mode!r} (choose {', '.join(MODES)})")
            cfg.insert_json5("mode", json.dumps(mode))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if not _file_sets(cfg, "scouting/multicast/enabled"):
            cfg.insert_json5("scouting/multicast/enabled", "false")
        if not config_file:
            cfg.insert_json5("transport/shared_memory/enabled", "false")
        give_up = give_up_s is not None and give_up_s > 0
        if not _file_sets(cfg, "connect/exit_on_failure"):
            cfg.insert_json5("connect/exit_on_failure", "true" if give_up else "false")
        if not _file_sets(cfg, "connect/timeout_ms"):
            cfg.insert_json5("connect/timeout_ms", str(round(give_up_s * 1000)) if give_up else "-1")
    except ZenohConfigError:
        raise
    except Exception as exc:
        raise ZenohConfigError(f"invalid Zenoh setting: {exc}") from None
    return cfg


def add_zenoh_args(parser: argparse.ArgumentParser, default_mode: str | None = None) -> None:
    """The connection flags every command shares."""
    g = parser.add_argument_group("Zenoh connection")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--mode", choices=MODES, default=default_mode,
                   help="Zenoh session mode (default: decided by the command)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="Zenoh JSON5 configuration (TLS, authentication, access control, ...); "
                        "the flags above override its endpoints and mode")
    g.add_argument("--namespace", default=DEFAULT_NS, metavar="NS",
                   help=f"key prefix shared by a coordinator and its workers (default: {DEFAULT_NS})")


@dataclass(frozen=True)
class ZenohFlags:
    """The connection flags of `add_zenoh_args`, as a value."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str | None = None
    zenoh_config: str | None = None
    namespace: str = DEFAULT_NS

    @classmethod
    def of(cls, args) -> "ZenohFlags":
        return cls(tuple(args.connect), tuple(args.listen), args.mode, args.zenoh_config, args.namespace)

    def connecting_by_default(self) -> "ZenohFlags":
        """A client that names no endpoint and no file connects to DEFAULT_CONNECT."""
        if not self.connect and not self.listen and not self.zenoh_config:
            return replace(self, connect=(DEFAULT_CONNECT,))
        return self

    def config(self, mode: str | None = None, give_up_s: float | None = None) -> zenoh.Config:
        """The session's configuration (`mode` where the flags name none)."""
        return make_config(mode=self.mode or mode, listen=self.listen, connect=self.connect,
                           config_file=self.zenoh_config, give_up_s=give_up_s)


def config_from_args(args, mode: str | None = None, give_up_s: float | None = None) -> zenoh.Config:
    return ZenohFlags.of(args).config(mode, give_up_s)


def endpoints(cfg: zenoh.Config, mode: str, keys=("connect/endpoints", "listen/endpoints")) -> list[str]:
    """The endpoints of the first of `keys` that `cfg` sets (a per-mode value read for `mode`),
    for messages: where a session of that mode connects or listens."""
    for key in keys:
        try:
            v = json.loads(cfg.get_json(key))
        except Exception:
            continue
        if isinstance(v, dict):  # per-mode values, e.g. {"router": [...], "peer": [...]}
            v = v.get(mode)
        if v:
            return [str(e) for e in v]
    return []


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now."""

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
