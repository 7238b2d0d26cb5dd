"""`python -m coordinator.router`: a standalone Zenoh router for coordinators and workers on several
machines.  It only routes (holds no job, serves no work) and stays up until SIGTERM or SIGINT.

    python -m coordinator.router --listen tcp/0.0.0.0:7447
    python -m coordinator.router --zenoh-config deploy/tls/router.json5

The configuration is built like every other command's (common/wire/zconfig.py): zenoh's defaults,
then the `--zenoh-config` file, then `--listen`/`--connect`; the mode is always "router".
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading

import zenoh

from common.wire.zconfig import ZenohConfigError, add_zenoh_args, config_from_args, endpoints


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m coordinator.router", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_zenoh_args(p, default_mode="router")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.mode != "router":
        print(f"router: --mode must be router (got {args.mode})", file=sys.stderr)
        return 2

    try:
        cfg = config_from_args(args, mode="router")
    except ZenohConfigError as exc:
        print(f"router: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    listen = endpoints(cfg, "router", ("listen/endpoints",))
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        print(f"router: cannot start on {', '.join(listen) or 'the default endpoints'}: {exc}", file=sys.stderr)
        return 1
    with session:
        print(f"router listening on {', '.join(listen) or 'the default endpoints'} (id {session.zid()})",
              file=sys.stderr, flush=True)
        while not stop.wait(1.0):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
