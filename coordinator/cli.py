"""`coordinator`: the GA run, the model tools (maze, trace, evaluate, bench) and the analysis."""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tomllib
from pathlib import Path

import numpy as np


class CLIError(Exception):
    """An error to report in one line, exit code 2."""


# ----------------------------------------------------------------------------- helpers

def _positions_arg(v: str) -> int:
    try:
        p = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a Position must be an integer, got {v!r}") from None
    if p < 1:
        raise argparse.ArgumentTypeError(f"a Position must be at least 1, got {p}")
    return p


def _init_arg(v: str) -> np.ndarray:
    try:
        vals = np.array([float(x) for x in v.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"--init needs 12 comma-separated numbers, got {v!r}") from None
    if vals.shape != (12,) or not np.isfinite(vals).all():
        raise argparse.ArgumentTypeError(f"--init needs 12 finite comma-separated numbers, got {len(vals)}")
    return vals


def _load_maze(path):
    from common.maze import MazeError, load_maze

    try:
        return load_maze(path)
    except MazeError as exc:
        raise CLIError(str(exc)) from None


def _load_genome(path):
    from common.genome import GenomeError, load_genome

    try:
        return load_genome(path)
    except GenomeError as exc:
        raise CLIError(str(exc)) from None


def _check_pos(maze, name, p):
    if p and not 1 <= p <= maze.positions:
        raise CLIError(f"--{name} {p} is outside the maze's Positions 1..{maze.positions}")


# ----------------------------------------------------------------------------- model tools

def cmd_maze(args) -> int:
    maze = _load_maze(args.maze)
    _check_pos(maze, "left", args.left)
    _check_pos(maze, "right", args.right)
    if args.json:
        print(json.dumps(maze.to_json(args.left, args.right)))
    else:
        print("\n".join(maze.render(args.left, args.right)))
    return 0


def cmd_trace(args) -> int:
    from common.evaluate import ModelParams, trace_episode

    maze = _load_maze(args.maze)
    _check_pos(maze, "left", args.left)
    _check_pos(maze, "right", args.right)
    g = _load_genome(args.genome)
    t = trace_episode(g, args.left, args.right, args.init, maze if args.maze else None,
                      ModelParams(t_max=args.steps))
    if args.json:
        print(json.dumps(t))
        return 0
    for row in maze.render(args.left, args.right, path=[tuple(p) for p in t["positions"]]):
        print(row)
    print(f"judgment {t['judgment']}, {t['steps']} steps, {t['crashes']} crashes, "
          f"perceived L={t['perceived']['L']} R={t['perceived']['R']}")
    return 0


def cmd_evaluate(args) -> int:
    from common.evaluate import check_arrangements, evaluate_population

    maze = _load_maze(args.maze)
    g = _load_genome(args.genome)
    try:
        arr = json.loads(Path(args.arrangements).read_text())
    except OSError as exc:
        raise CLIError(f"cannot read {args.arrangements}: {exc.strerror}") from None
    except ValueError as exc:
        raise CLIError(f"{args.arrangements} is not JSON: {exc}") from None
    try:
        arr = check_arrangements(arr, maze.positions)
    except ValueError as exc:
        raise CLIError(f"{args.arrangements}: {exc}") from None
    scores, _ = evaluate_population(g[None, :], arr, maze if args.maze else None)
    s = {"task1": int(scores[0, 0]), "task2": int(scores[0, 1]), "task3": int(scores[0, 2]), "total": int(scores[0, 3])}
    print(json.dumps(s) if args.json else "  ".join(f"{k} {v}" for k, v in s.items()))
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_kernel

    res = bench_kernel(seconds=args.seconds, cores=args.cores)
    if args.json:
        print(json.dumps({k: res[k] for k in ("agent_steps_per_s_1core", "agent_steps_per_s_all", "cores")}))
    else:
        print(f"machine: {res['machine']}")
        print(f"workload: {res['workload']}")
        print(f"1 core : {res['agent_steps_per_s_1core'] / 1e6:8.2f} M agent-steps/s")
        print(f"{res['cores']} cores: {res['agent_steps_per_s_all'] / 1e6:8.2f} M agent-steps/s")
    return 0


# ----------------------------------------------------------------------------- run

def _run_config(args):
    from .rundir import RunConfig, RunDirError

    values = {}
    if args.config:
        try:
            values.update(tomllib.loads(Path(args.config).read_text()))
        except OSError as exc:
            raise CLIError(f"cannot read {args.config}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise CLIError(f"{args.config} is not valid TOML: {exc}") from None
    transport_keys = {f.name for f in dataclasses.fields(_transport_cls())}
    run_section = {k: v for k, v in values.items() if k not in transport_keys}
    tr_section = {k: v for k, v in values.items() if k in transport_keys}
    for f in dataclasses.fields(RunConfig):
        v = getattr(args, f.name, None)
        if v is not None:
            run_section[f.name] = v
    try:
        cfg = RunConfig.from_dict(run_section)
    except (RunDirError, TypeError) as exc:
        raise CLIError(f"bad settings: {exc}") from None
    tr = _transport_cls()(**tr_section)
    for name in ("workers", "mode", "zenoh_config", "namespace", "target_item_s"):
        v = getattr(args, name, None)
        if v is not None:
            setattr(tr, name, v)
    if args.listen:
        tr.listen = args.listen
    if args.connect:
        tr.connect = args.connect
    return cfg, tr


def _transport_cls():
    from .run import Transport

    return Transport


def cmd_run(args) -> int:
    from common.keys import check_ns
    from common.zconfig import ZenohConfigError

    from .rundir import RunDirError
    from .run import run
    from .server import PoolError

    if args.resume:
        from .rundir import RunConfig

        given = [f.name for f in dataclasses.fields(RunConfig) if getattr(args, f.name, None) is not None]
        if given or args.config:
            raise CLIError("--resume takes the run's settings from RUN_DIR/settings.json; drop "
                           + ", ".join(["--" + g.replace("_", "-") for g in given] + (["--config"] if args.config else [])))
    cfg, tr = _run_config(args)
    try:
        check_ns(tr.namespace)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if cfg.maze:
        _load_maze(cfg.maze)
    try:
        summary = run(cfg, tr, out=Path(args.out), resume=Path(args.resume) if args.resume else None,
                      quiet=args.quiet, jsonl=args.jsonl, stop_after=args.stop_after)
    except (RunDirError, ZenohConfigError, PoolError) as exc:
        raise CLIError(str(exc)) from None
    if args.jsonl:
        print(json.dumps({"summary": summary}), flush=True)
    else:
        print(f"run {summary['run_dir']}: {summary['generations']} generations, "
              f"{summary['agent_steps']:,} agent-steps in {summary['wall_s']:.1f} s "
              f"({summary['agent_steps_per_s'] / 1e6:.2f} M/s), {summary['workers']} workers, "
              f"{summary['items']} items, {summary['items_requeued']} requeued", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- parser

def parser() -> argparse.ArgumentParser:
    from common.zconfig import add_zenoh_args

    p = argparse.ArgumentParser(prog="coordinator", description=__doc__)
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="evolve a population with the worker pool (the main job)")
    r.add_argument("--config", metavar="RUN.toml", help="settings file (flags override it)")
    r.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last checkpoint")
    r.add_argument("--out", default="runs", help="parent of run directories (default: runs)")
    r.add_argument("--name", help="run name (default: tmaze)")
    r.add_argument("--seed", type=int, help="run seed (default: 1)")
    r.add_argument("--generations", type=int, help="generations (default: 1500)")
    r.add_argument("--population", type=int, help="population size (default: 1000)")
    r.add_argument("--elites", type=int, help="elites copied unchanged (default: 10)")
    r.add_argument("--mutation", type=float, help="mutation half-range (default: 0.01)")
    r.add_argument("--init-weight", dest="init_weight", type=float, help="initial weight half-range (default: 0.3)")
    r.add_argument("--init-eta", dest="init_eta", type=float, help="initial learning-rate half-range (default: 0.03)")
    r.add_argument("--trials", type=int, help="trials per task (default: 10)")
    r.add_argument("--t-max", dest="t_max", type=int, help="steps per episode (default: 500)")
    r.add_argument("--maze", help="maze file (default: the spec's maze)")
    r.add_argument("--workers", type=int, help="local worker processes (default: one per core; 0: none)")
    r.add_argument("--target-item-s", dest="target_item_s", type=float, help=argparse.SUPPRESS)
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--jsonl", action="store_true", help="one JSON object per generation on stdout")
    r.add_argument("--stop-after", type=int, default=None, help=argparse.SUPPRESS)
    add_zenoh_args(r)
    r.set_defaults(func=cmd_run, namespace=None)

    m = sub.add_parser("maze", help="print the maze (and token cells)")
    m.add_argument("--maze", help="maze file (default: the spec's maze)")
    m.add_argument("--left", type=_positions_arg, default=0, help="token L Position")
    m.add_argument("--right", type=_positions_arg, default=0, help="token R Position")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_maze)

    t = sub.add_parser("trace", help="run one episode in-process and show it")
    t.add_argument("--genome", required=True, help="genome .npz")
    t.add_argument("--left", type=_positions_arg, default=0, help="token L Position")
    t.add_argument("--right", type=_positions_arg, default=0, help="token R Position")
    t.add_argument("--init", type=_init_arg, default=None, metavar="x1,...,x12", help="initial inputs")
    t.add_argument("--maze", help="maze file")
    t.add_argument("--steps", type=int, default=500, help=argparse.SUPPRESS)
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_trace)

    e = sub.add_parser("evaluate", help="score one genome on given arrangements")
    e.add_argument("--genome", required=True)
    e.add_argument("--arrangements", required=True, metavar="A.json")
    e.add_argument("--maze", help="maze file")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_evaluate)

    b = sub.add_parser("bench", help="time the kernel on one core and on all cores")
    b.add_argument("--json", action="store_true")
    b.add_argument("--seconds", type=float, default=3.0, help="minimum seconds per measurement")
    b.add_argument("--cores", type=int, default=None, help="cores for the all-cores figure (default: all)")
    b.set_defaults(func=cmd_bench)

    try:
        from .analysis_cli import add_analysis_commands
    except ImportError:
        pass
    else:
        add_analysis_commands(sub)
    return p


def _terminate(signum, frame):
    raise SystemExit(128 + signum)  # unwind: local workers are stopped, files closed


def main(argv=None) -> int:
    import signal

    signal.signal(signal.SIGTERM, _terminate)
    p = parser()
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return args.func(args)
    except CLIError as exc:
        print(f"coordinator {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"coordinator {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
