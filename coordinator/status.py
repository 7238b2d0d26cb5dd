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
import sys
import time

from common.wire import keys
from common.wire.codec import ProtocolError
from common.wire.status import JobStatus
from common.wire.zconfig import ZenohConfigError, add_zenoh_args, config_from_args

from .errors import CLIError
from .progress import fmt_duration

log = logging.getLogger("coordinator.status")
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def ask(session, ns: str, timeout: float) -> list[JobStatus]:
    """The status of every job that answers within `timeout`, by job id."""
    out = {}
    for reply in session.get(keys.any_status(ns), timeout=timeout):
        if reply.ok is None:
            continue
        try:
            st = JobStatus.decode(reply.ok.payload.to_bytes())
        except ProtocolError as exc:
            log.warning("dropped a malformed status from %s: %s", reply.ok.key_expr, exc)
            continue
        if str(reply.ok.key_expr) == keys.job_status(ns, st.job):
            out[st.job] = st
    return [out[k] for k in sorted(out)]


def as_json(jobs: list[JobStatus]) -> dict:
    return {"jobs": [{k: v for k, v in j.to_obj().items() if k != "workers"} for j in jobs],
            "workers": [{"job": j.job, **w} for j in jobs for w in j.to_obj()["workers"]]}


def _table(header: list[str], rows: list[list]) -> list[str]:
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]


def render(jobs: list[JobStatus]) -> str:
    if not jobs:
        return "no job answered (is a coordinator running on this network and namespace?)"
    lines = _table(["job", "kind", "name", "seed", "progress", "items done", "in flight", "queued", "requeued",
                    "M steps/s", "ETA"],
                   [[j.job, j.kind, j.name, "-" if j.seed is None else j.seed, f"{j.unit} {j.done}/{j.total}",
                     j.items_done, j.in_flight, j.queued, j.requeued, f"{j.rate / 1e6:.2f}", fmt_duration(j.eta_s)]
                    for j in jobs])
    rows = [[w.id, w.host, j.job, w.items, w.leases, f"{w.rate / 1e6:.2f}", f"{w.last_seen_s:.1f} s ago", w.errors]
            for j in jobs for w in j.workers]
    lines += [""] + (_table(["worker", "host", "job", "items", "leases", "M steps/s", "last seen", "errors"], rows)
                     if rows else ["no worker has asked these jobs for work yet"])
    return "\n".join(lines)


def cmd_status(args) -> int:
    import zenoh

    if not args.connect and not args.listen and not args.zenoh_config:
        args.connect = [DEFAULT_CONNECT]
    try:
        keys.check_ns(args.namespace)
        cfg = config_from_args(args, mode="client")
        # a probe: give up on a router that is not there instead of waiting for it
        cfg.insert_json5("connect/timeout_ms", str(int(args.connect_timeout * 1000)))
        cfg.insert_json5("connect/exit_on_failure", "true")
    except (ValueError, ZenohConfigError) as exc:
        raise CLIError(str(exc)) from None
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        raise CLIError(f"cannot reach the Zenoh network at {', '.join(args.connect) or 'the configured endpoints'} "
                       f"({type(exc).__name__}: {exc})") from None
    with session:
        try:
            while True:
                jobs = ask(session, args.namespace, args.timeout)
                text = json.dumps(as_json(jobs)) if args.json else render(jobs)
                if not args.watch:
                    print(text, flush=True)
                    return 0
                stamp = time.strftime("%H:%M:%S")
                print("\x1b[H\x1b[2J" + f"coordinator status  {stamp}  (Ctrl-C to stop)\n\n" + text, flush=True)
                time.sleep(1.0)
        except KeyboardInterrupt:  # how --watch ends
            print(file=sys.stderr)
            return 0


def add_commands(sub) -> None:
    s = sub.add_parser("status", help="the jobs and workers on the Zenoh network")
    s.add_argument("--json", action="store_true", help="one JSON object: {jobs: [...], workers: [...]}")
    s.add_argument("--watch", action="store_true", help="redraw every second until Ctrl-C")
    s.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the jobs' answers (default: 2)")
    s.add_argument("--connect-timeout", type=float, default=5.0,
                   help="seconds to wait for the router before giving up (default: 5)")
    add_zenoh_args(s, default_mode="client")
    s.set_defaults(func=cmd_status)
