"""`coordinator`: the GA run, the model tools (maze, trace, evaluate, bench) and the analysis."""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from dataclasses import dataclass
from typing import Callable

from common.exit import entry_point
from common.ops import LOG_LEVELS

from . import model_commands, status
from .analysis import commands as analysis
from .analysis import landscape
from .errors import CLIError, UsageError
from .ga import commands as ga
from .study import commands as study


class _Parser(argparse.ArgumentParser):
    """argparse's parser whose error is two lines: a short usage (the full one of `run` is
    fourteen) and the error; --help still lists everything."""

    def error(self, message):
        positionals = [a.metavar or a.dest for a in self._actions
                       if not a.option_strings and not isinstance(a, argparse._SubParsersAction)]
        usage = " ".join([self.prog, *map(str, positionals), "[options]"])
        self.exit(2, f"usage: {usage}  (all options: {self.prog} --help)\n{self.prog}: error: {message}\n")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coordinator", description=__doc__)
    p.add_argument("--log-level", default="WARNING", choices=LOG_LEVELS)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    ga.add_commands(sub)
    model_commands.add_commands(sub)
    analysis.add_commands(sub)
    landscape.add_commands(sub)
    study.add_commands(sub)
    status.add_commands(sub)
    return p


def commands(p: argparse.ArgumentParser | None = None) -> dict[str, argparse.ArgumentParser]:
    """{command: its parser}, read off the parser itself (the tests walk every one)."""
    p = p or parser()
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


@dataclass(frozen=True)
class Parsed:
    """A command line, checked: the command's name, the log level, its `main` and the frozen value
    its checks made of its arguments (the code below takes that value, never the Namespace)."""

    command: str
    log_level: str
    main: Callable[[object], int]
    value: object


def parse(argv=None) -> Parsed:
    """The arguments, parsed and checked: each command's `value_of(args)` (set as its parser's
    default) checks every argument and the files they name before the command writes or
    connects anything, and returns the command's frozen value.  Bad input ends here with exit 2:
    a bad argument the argparse way (usage line, then one error line), a bad file in one line."""
    p = parser()
    args = p.parse_args(argv)
    try:
        value = args.value_of(args)
    except UsageError as exc:
        commands(p)[args.command].error(" ".join(str(exc).split()))
    except CLIError as exc:
        print(f"coordinator {args.command}: {' '.join(str(exc).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    return Parsed(args.command, args.log_level, args.main, value)


def _terminate(signum, frame):
    raise SystemExit(128 + signum)  # unwind: local workers are stopped, files closed


def main(argv=None) -> int:
    signal.signal(signal.SIGTERM, _terminate)
    cmd = parse(argv)
    detail = cmd.log_level in ("DEBUG", "INFO")  # a user's terminal gets plain lines; a debug log, times and levels
    logging.basicConfig(level=cmd.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s" if detail
                        else "%(name)s: %(message)s")
    try:
        return cmd.main(cmd.value)
    except CLIError as exc:
        print(f"coordinator {cmd.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"coordinator {cmd.command}: interrupted", file=sys.stderr)
        return 130


entry = entry_point(main, "coordinator")


if __name__ == "__main__":
    entry()
