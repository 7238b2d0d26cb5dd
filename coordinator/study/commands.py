"""`coordinator study STUDY.toml`: a grid of GA runs through one worker pool, the paper's claims
measured across seeds."""
from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from common.settings import SettingsError, add_flags
from common.wire.zconfig import add_zenoh_args

from ..argcheck import settings_from_args, validate_transport
from ..errors import CLIError, UsageError
from ..ga.commands import RUN_ERRORS, speed_text
from ..pool.session import Transport
from ..pool.settings import PoolSettings
from .run import StudyError, run_study
from .spec import MAX_SEEDS, StudySpec, load_study


@dataclass(frozen=True)
class StudyCommand:
    """`coordinator study`'s arguments, checked."""

    study: StudySpec  # the file, with only the --cell cells if given
    out: Path  # the study directory
    transport: Transport
    concurrency: int | None = None  # runs in flight (None: enough to keep every worker busy)
    quiet: bool = False
    json: bool = False


def validate(args) -> StudyCommand:
    """Every argument of `coordinator study` and every run of its file, before anything is
    written (coordinator/argcheck.py)."""

    try:
        study = load_study(Path(args.study))
        if args.cell:
            study = only_cells(study, args.cell)
        for cell, seed in study.runs():  # every run's spec is built now: a bad seed fails here
            cell.run_spec(seed)
    except SettingsError as exc:
        raise CLIError(str(exc)) from None
    if args.concurrency is not None and not 1 <= args.concurrency <= MAX_SEEDS:  # more would be the same
        raise UsageError(f"--concurrency {args.concurrency} is outside its range 1..{MAX_SEEDS}")
    out = Path(args.out) if args.out else Path("studies") / study.name
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    return StudyCommand(study, out, validate_transport(args, settings_from_args(PoolSettings, args)),
                        args.concurrency, args.quiet, args.json)


def only_cells(study, names: list[str]):
    """The study with only the named cells (in the file's order), or SettingsError naming a cell
    the file does not have."""

    have = [c.name for c in study.cells]
    unknown = [n for n in names if n not in have]
    if unknown:
        raise SettingsError(f"--cell {unknown[0]}: the study {study.name} has no such cell (its cells: {', '.join(have)})")
    return dataclasses.replace(study, cells=tuple(c for c in study.cells if c.name in names))


def cmd_study(c: StudyCommand) -> int:
    try:
        summary = run_study(c.study, c.out, c.transport, concurrency=c.concurrency, quiet=c.quiet)
    except (StudyError, *RUN_ERRORS) as exc:
        raise CLIError(str(exc)) from None
    if c.json:
        print(json.dumps(summary))
    else:
        print(f"study {summary['study']}: {summary['runs']} runs ({summary['computed']} computed now), "
              f"{speed_text(summary)}; {summary['page']}", file=sys.stderr)
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("study", help="a grid of GA runs on one pool, and the paper's claims across seeds")
    s.add_argument("study", metavar="STUDY.toml", help="the study file (docs/REPLICATION.md, studies/paper.toml)")
    s.add_argument("--out", help="study directory (default: studies/<name>)")
    s.add_argument("--concurrency", type=int, default=None, metavar="K",
                   help="runs in flight at once (default: enough to keep every worker busy)")
    s.add_argument("--cell", action="append", default=[], metavar="NAME",
                   help="run only this cell of the file (repeatable); the tables then cover only the cells run, "
                        "until the study is run whole")
    s.add_argument("--quiet", action="store_true", help="no progress display")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_flags(s, PoolSettings, "local pool")
    add_zenoh_args(s)
    s.set_defaults(value_of=validate, main=cmd_study)
