"""`coordinator run`: settings from defaults, then `--config RUN.toml`, then flags."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from common.settings import SettingsError, add_flags, from_mapping, given, load_toml, to_mapping
from common.wire.zconfig import ZenohConfigError, add_zenoh_args

from ..argcheck import validate_transport
from ..errors import CLIError, UsageError
from ..pool.server import PoolError
from ..pool.session import Transport
from ..pool.settings import PoolSettings
from ..spec import MAX_GENERATIONS, RunSpec, add_spec_flags, given_flat
from .run import CHECKPOINT_S, MAX_CHECKPOINT_S, run
from .rundir import RunDirError

RUN_ERRORS = (RunDirError, ZenohConfigError, PoolError, ValueError)  # what a run or a study says as CLIError


def speed_text(summary: dict) -> str:
    """The agent-steps, wall time and rate of a run's or a study's summary, for its last line."""
    return (f"{summary['agent_steps']:,} agent-steps in {summary['wall_s']:.1f} s "
            f"({summary['agent_steps_per_s'] / 1e6:.2f} M/s)")


def settings_of(args) -> tuple[RunSpec, PoolSettings]:
    """The run spec and the pool settings: defaults < the TOML file < flags."""
    try:
        values = load_toml(args.config) if args.config else {}
    except SettingsError as exc:
        raise CLIError(str(exc)) from None
    pool_keys = set(to_mapping(PoolSettings()))
    pool = {k: v for k, v in values.items() if k in pool_keys}
    where = f"settings in {args.config}"
    try:
        spec = RunSpec().with_flat({k: v for k, v in values.items() if k not in pool_keys}, where, sorted(pool_keys))
        spec = spec.with_flat(given_flat(args), "settings")
        from_mapping(PoolSettings, pool, where)  # the file is checked on its own, even where a flag overrides it
        pool = from_mapping(PoolSettings, {**pool, **given(PoolSettings, args)}, where)
    except SettingsError as exc:
        raise CLIError(f"bad settings: {exc}") from None
    return spec, pool


@dataclass(frozen=True)
class RunCommand:
    """`coordinator run`'s arguments, checked."""

    spec: RunSpec  # defaults < --config < flags
    transport: Transport
    out: Path  # the parent of run directories
    resume: Path | None  # the run directory to go on with
    quiet: bool = False
    jsonl: bool = False
    stop_after: int | None = None  # (tests) stop after this many generations
    checkpoint_s: float = CHECKPOINT_S  # at most one checkpoint this often, in seconds (and one at every stop)

    @property
    def run_dir(self) -> Path:
        return self.resume if self.resume is not None else self.out / self.spec.run_name


def validate(args) -> RunCommand:
    """Every argument of `coordinator run`, before anything is written (coordinator/argcheck.py)."""

    if args.resume:
        flags = ["--" + k.replace("_", "-") for k in given_flat(args)] + (["--config"] if args.config else [])
        if flags:
            raise UsageError("--resume takes the run's settings from RUN_DIR/settings.json; drop " + ", ".join(flags))
    if args.stop_after is not None and not 1 <= args.stop_after <= MAX_GENERATIONS:
        raise UsageError(f"--stop-after {args.stop_after} is outside its range 1..{MAX_GENERATIONS}")
    if not 0.0 <= args.checkpoint_every <= MAX_CHECKPOINT_S:  # (NaN fails it too)
        raise UsageError(f"--checkpoint-every {args.checkpoint_every} is outside its range 0..{MAX_CHECKPOINT_S:.0f}")
    spec, pool = settings_of(args)  # each flag is in its bounds already; with the file: one line
    return RunCommand(spec, validate_transport(args, pool), Path(args.out), Path(args.resume) if args.resume else None,
                      args.quiet, args.jsonl, args.stop_after, args.checkpoint_every)


def cmd_run(c: RunCommand) -> int:
    run_dir = c.run_dir
    try:
        summary = run(c.spec, c.transport, out=c.out, resume=c.resume, quiet=c.quiet, jsonl=c.jsonl,
                      stop_after=c.stop_after, checkpoint_s=c.checkpoint_s)
    except RUN_ERRORS as exc:
        raise CLIError(str(exc)) from None
    except KeyboardInterrupt:
        if (run_dir / "checkpoint.npz").exists():
            print(f"coordinator run: interrupted; go on with: coordinator run --resume {run_dir}", file=sys.stderr)
            return 130
        raise
    if c.jsonl:
        print(json.dumps({"summary": summary}), flush=True)
    else:
        print(f"run {summary['run_dir']}: {summary['generations']} generations, {speed_text(summary)}, "
              f"{summary['workers']} workers, {summary['items']} items, {summary['items_requeued']} requeued",
              file=sys.stderr)
    return 0


def add_commands(sub) -> None:
    r = sub.add_parser("run", help="evolve a population with the worker pool (the main job)")
    r.add_argument("--config", metavar="RUN.toml", help="settings file, flat keys as the flags below (flags override it)")
    r.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last checkpoint")
    r.add_argument("--out", default="runs", help="parent of run directories (default: runs)")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--jsonl", action="store_true", help="one JSON object per generation on stdout")
    r.add_argument("--stop-after", type=int, default=None, help=argparse.SUPPRESS)
    r.add_argument("--checkpoint-every", type=float, default=CHECKPOINT_S, metavar="SECONDS",
                   help=f"write a checkpoint at most this often (default {CHECKPOINT_S:.0f}; 0: every generation); "
                        "after a crash a resume repeats at most this much work, with the same results")
    add_spec_flags(r)
    add_flags(r, PoolSettings, "local pool")
    add_zenoh_args(r)
    r.set_defaults(value_of=validate, main=cmd_run)

