"""`coordinator`: the GA run, the model tools (maze, trace, evaluate, bench) and the analysis."""
from __future__ import annotations

import argparse
import logging
import signal
import sys

from .errors import CLIError


def parser() -> argparse.ArgumentParser:
    from . import status, tools
    from .analysis import commands as analysis
    from .ga import commands as ga
    from .study import commands as study

    p = argparse.ArgumentParser(prog="coordinator", description=__doc__)
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    ga.add_commands(sub)
    tools.add_commands(sub)
    analysis.add_commands(sub)
    study.add_commands(sub)
    status.add_commands(sub)
    return p


def _terminate(signum, frame):
    raise SystemExit(128 + signum)  # unwind: local workers are stopped, files closed


def main(argv=None) -> int:
    signal.signal(signal.SIGTERM, _terminate)
    args = parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return args.func(args)
    except CLIError as exc:
        print(f"coordinator {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"coordinator {args.command}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The `coordinator` command: main(), then out without the interpreter's shutdown (common/exit.py)."""
    from common.exit import exit_now

    exit_now(main())


if __name__ == "__main__":
    entry()
