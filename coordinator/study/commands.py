"""`coordinator study STUDY.toml`: a grid of GA runs through one worker pool, the paper's claims
measured across seeds."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from common.settings import SettingsError, add_flags, from_mapping, given
from common.wire.zconfig import ZenohConfigError, add_zenoh_args

from ..errors import CLIError
from ..ga.rundir import RunDirError
from ..pool.server import PoolError
from ..pool.session import PoolSettings, Transport


def cmd_study(args) -> int:
    from .run import StudyError, run_study
    from .spec import load_study

    try:
        study = load_study(Path(args.study))
        pool = from_mapping(PoolSettings, given(PoolSettings, args))
    except SettingsError as exc:
        raise CLIError(str(exc)) from None
    if args.concurrency is not None and args.concurrency < 1:
        raise CLIError("--concurrency must be at least 1")
    out = Path(args.out) if args.out else Path("studies") / study.name
    try:
        tr = Transport.from_args(args, pool)
        summary = run_study(study, out, tr, concurrency=args.concurrency, quiet=args.quiet)
    except (StudyError, RunDirError, ZenohConfigError, PoolError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"study {summary['study']}: {summary['runs']} runs ({summary['computed']} computed now), "
              f"{summary['agent_steps']:,} agent-steps in {summary['wall_s']:.1f} s "
              f"({summary['agent_steps_per_s'] / 1e6:.2f} M/s); {summary['page']}", file=sys.stderr)
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("study", help="a grid of GA runs on one pool, and the paper's claims across seeds")
    s.add_argument("study", metavar="STUDY.toml", help="the study file (docs/REPLICATION.md, studies/paper.toml)")
    s.add_argument("--out", help="study directory (default: studies/<name>)")
    s.add_argument("--concurrency", type=int, default=None, metavar="K",
                   help="runs in flight at once (default: enough to keep every worker busy)")
    s.add_argument("--quiet", action="store_true", help="no progress display")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_flags(s, PoolSettings, "local pool")
    add_zenoh_args(s)
    s.set_defaults(func=cmd_study)
