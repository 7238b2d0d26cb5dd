"""`coordinator status`: every job on the Zenoh network and the workers computing for them.

    coordinator status [--connect EP] [--zenoh-config FILE] [--json] [--watch]

Asks `{ns}/job/*/status` (every GA run, study and sweep answers on its own key) and prints one
table of jobs and one of workers; `--json` prints the same as one object, `--watch` redraws
every second until Ctrl-C.  It connects like a worker (default tcp/127.0.0.1:7447), with the
same flags, so it works through TLS and user/password routers.
"""
from __future__ import annotations

import json
import logging
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common.settings import add_flags, check, setting
from common.wire import keys
from common.wire.codec import MAX_MESSAGE_BYTES, ProtocolError
from common.wire.status import JobStatus
from common.wire.zconfig import DEFAULT_CONNECT, ZenohConfigError, add_zenoh_args, make_config

from .argcheck import settings_from_args
from .errors import CLIError, UsageError
from .ga.rundir import RunDir
from .progress import fmt_duration

log = logging.getLogger("coordinator.status")


def query_statuses(session, ns: str, timeout: float) -> tuple[list[JobStatus], int]:
    """The status of every job that answers within `timeout`, by job id, and how many answers
    were dropped.  Every answer is received (no consolidation: a rogue answering on a real
    job's key cannot replace that job's answer) and judged on its own: garbage, a message over
    the wire's size limit, a status on another key than its job's, an error reply or a second
    answer for one job is dropped and counted, and never hides another job."""

    out: dict[str, JobStatus] = {}
    dropped = 0
    for reply in session.get(keys.any_status(ns), timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            dropped += 1
            log.info("dropped an error reply to the status query")
            continue
        key = str(reply.ok.key_expr)
        try:
            payload = reply.ok.payload
            if len(payload) > MAX_MESSAGE_BYTES:
                raise ProtocolError(f"status of {len(payload)} bytes is larger than {MAX_MESSAGE_BYTES}")
            st = JobStatus.decode(payload.to_bytes())
            if key != keys.job_status(ns, st.job):
                raise ProtocolError(f"status of job {st.job!r} on another key")
            if st.job in out:
                raise ProtocolError(f"a second status of job {st.job!r}")
        except ProtocolError as exc:
            dropped += 1
            log.info("dropped a status answer on %s: %s", key, exc)
            continue
        out[st.job] = st
    return [out[k] for k in sorted(out)], dropped


def as_json(jobs: list[JobStatus], dropped: int = 0) -> dict:
    return {"jobs": [{k: v for k, v in j.to_obj().items() if k != "workers"} for j in jobs],
            "workers": [{"job": j.job, **w} for j in jobs for w in j.to_obj()["workers"]],
            "dropped": dropped}


def _table(header: list[str], rows: list[list]) -> list[str]:
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]


def render(jobs: list[JobStatus], dropped: int = 0) -> str:
    note = [] if not dropped else ["", f"{dropped} answers dropped (malformed, too large, on another job's key, "
                                       "a job's second answer, or errors); see --log-level INFO"]
    if not jobs:
        return "\n".join(["no job answered (is a coordinator running on this network and namespace?)"] + note)
    lines = _table(["job", "kind", "name", "seed", "progress", "items done", "in flight", "queued", "requeued",
                    "M steps/s", "ETA", "other ids"],
                   [[j.job, j.kind, j.name, "-" if j.seed is None else j.seed, f"{j.unit} {j.done}/{j.total}",
                     j.items_done, j.in_flight, j.queued, j.requeued, f"{j.rate / 1e6:.2f}", fmt_duration(j.eta_s),
                     j.other_workers]
                    for j in jobs])
    rows = [[w.id, w.host, j.job, w.items, w.leases, f"{w.rate / 1e6:.2f}", f"{w.last_seen_s:.1f} s ago", w.errors]
            for j in jobs for w in j.workers]
    lines += [""] + (_table(["worker", "host", "job", "items", "leases", "M steps/s", "last seen", "errors"], rows)
                     if rows else ["no worker has delivered a result to these jobs yet"])
    others = sum(j.other_workers for j in jobs)
    if others:  # identities that asked but delivered nothing are not listed (made-up ids cost nothing)
        lines.append(f"(and {others} identities that have not delivered: 'other ids' above)")
    return "\n".join(lines + note)


@dataclass(frozen=True)
class StatusSettings:
    """Every flag of `coordinator status` but the Zenoh connection's (common/wire/zconfig.py)."""

    json: bool = setting(False, "one JSON object: {jobs: [...], workers: [...]}")
    watch: bool = setting(False, "redraw every second until Ctrl-C")
    timeout: float = setting(2.0, "seconds to wait for the jobs' answers", lo=0.01, hi=3600.0)
    connect_timeout: float = setting(5.0, "seconds to wait for the router before giving up", lo=0.01, hi=3600.0)

    def __post_init__(self):
        check(self)


def endpoints_of(path: Path) -> list[str]:
    """The endpoints a run's (or a study's) pool told its local workers, from its events.jsonl
    (the last `pool` event), or [] if it has none."""
    try:
        lines = (Path(path) / "events.jsonl").read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    for line in reversed(lines):
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if isinstance(ev, dict) and ev.get("event") == "pool" and isinstance(ev.get("endpoints"), list):
            return [str(e) for e in ev["endpoints"]]
    return []


def running_here(roots=(Path("runs"), Path("studies"))) -> list[Path]:
    """Run and study directories under `roots` whose coordinator is running now (its lock held)."""

    def running(p: Path) -> bool:  # a run holds its own lock; a study's runs hold theirs
        return RunDir.in_use(p) or (p / "runs").is_dir() and any(RunDir.in_use(r) for r in (p / "runs").iterdir())

    return [p for root in roots if root.is_dir() for p in sorted(root.iterdir()) if p.is_dir() and running(p)]


@dataclass(frozen=True)
class StatusCommand:
    """`coordinator status`'s arguments, checked."""

    settings: StatusSettings
    cfg: zenoh.Config  # the client session's (a probe: it gives up on an absent router)
    connect: tuple[str, ...]  # where it connects (for messages)
    namespace: str


def validate(args) -> StatusCommand:
    """Every argument of `coordinator status` (coordinator/argcheck.py)."""
    st = settings_from_args(StatusSettings, args)
    if args.dirs and (args.connect or args.listen):
        raise UsageError("give run directories or --connect/--listen, not both")
    connect = list(args.connect)
    if not connect and not args.listen and not args.zenoh_config:
        dirs = [Path(d) for d in args.dirs] or running_here()
        for d in args.dirs:
            if not (Path(d) / "events.jsonl").is_file():
                raise CLIError(f"{d} is not a run or study directory (no events.jsonl)")
        connect = list(dict.fromkeys(e for d in dirs for e in endpoints_of(d)))
        if args.dirs and not connect:
            raise CLIError(f"{', '.join(args.dirs)}: no pool endpoint recorded (has its coordinator started?)")
        connect = connect or [DEFAULT_CONNECT]
    try:
        keys.check_ns(args.namespace)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        cfg = make_config(mode=args.mode or "client", listen=args.listen, connect=connect, config_file=args.zenoh_config)
        # a probe: give up on a router that is not there instead of waiting for it
        cfg.insert_json5("connect/timeout_ms", str(int(st.connect_timeout * 1000)))
        cfg.insert_json5("connect/exit_on_failure", "true")
    except (ValueError, ZenohConfigError) as exc:
        raise CLIError(str(exc)) from None
    return StatusCommand(st, cfg, tuple(connect), args.namespace)


def _reason(exc: Exception) -> str:
    """zenoh's error text without the Rust source location it carries ("... at /home/.../x.rs:12.")."""

    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", text).strip().rstrip(".") or type(exc).__name__


def cmd_status(c: StatusCommand) -> int:
    st = c.settings
    try:
        session = zenoh.open(c.cfg)
    except Exception as exc:
        raise CLIError(f"cannot reach the Zenoh network at {', '.join(c.connect) or 'the configured endpoints'} "
                       f"({_reason(exc)}); is its coordinator running?") from None
    with session:
        try:
            while True:
                jobs, dropped = query_statuses(session, c.namespace, st.timeout)
                text = json.dumps(as_json(jobs, dropped)) if st.json else render(jobs, dropped)
                if not st.watch:
                    print(text, flush=True)
                    return 0
                stamp = time.strftime("%H:%M:%S")
                print("\x1b[H\x1b[2J" + f"coordinator status  {stamp}  (Ctrl-C to stop)\n\n" + text, flush=True)
                time.sleep(1.0)
        except KeyboardInterrupt:  # how --watch ends
            print(file=sys.stderr)
            return 0


def add_commands(sub) -> None:
    s = sub.add_parser("status", help="the jobs and workers on the Zenoh network",
                       description="The jobs and workers on a Zenoh network: that of the run or study directories "
                                   "given, else of the runs and studies running here (under ./runs and ./studies), "
                                   "else --connect's (default tcp/127.0.0.1:7447).")
    s.add_argument("dirs", nargs="*", metavar="DIR", help="run or study directories: their pool's endpoints")
    add_flags(s, StatusSettings)
    add_zenoh_args(s, default_mode="client")
    s.set_defaults(value_of=validate, main=cmd_status)
