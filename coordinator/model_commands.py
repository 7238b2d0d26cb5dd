"""The model commands: `coordinator maze`, `trace`, `evaluate`, `bench` (in-process, no Zenoh)."""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.model.genome import N_IN, GenomeError, load_genome
from common.model.maze import RENDER_LEGEND
from common.model.mazecheck import check_maze
from common.settings import add_flags, check, setting

from .argcheck import limits, settings_from_args, spec_from_flags
from .bench import bench_kernel, bench_run
from .errors import CLIError, UsageError
from .ga.rundir import RunDirError
from .pool.settings import PoolSettings
from .spec import RunSpec, add_spec_flags

MODEL = ("model", "maze")  # the spec groups a single-genome tool takes


def positions_arg(v: str) -> int:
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
        raise argparse.ArgumentTypeError(f"--init needs {N_IN} comma-separated numbers, got {v!r}") from None
    if vals.shape != (N_IN,) or not np.isfinite(vals).all():
        raise argparse.ArgumentTypeError(f"--init needs {N_IN} finite comma-separated numbers, got {len(vals)}")
    return vals


def model_spec(args) -> RunSpec:
    """The spec of a single-genome command: the model flags and --maze over the defaults."""
    return spec_from_flags(args, MODEL)


def load_genome_arg(path):
    try:
        return load_genome(path)
    except GenomeError as exc:
        raise CLIError(str(exc)) from None


def check_position(maze, name, p):
    if p and not 1 <= p <= maze.positions:
        raise UsageError(f"--{name} {p} is outside the maze's Positions 1..{maze.positions}")


@dataclass(frozen=True)
class BenchSettings:
    """`coordinator bench`."""

    seconds: float = setting(3.0, "minimum seconds per measurement", lo=0.01, hi=3600.0)
    cores: int | None = setting(None, "cores for the all-cores figure (default: all)", lo=1,
                                hi=limits(PoolSettings, "workers")[1])
    no_share: bool = setting(False, "run every episode alone, without the trials' shared prefixes (the same "
                             "outcomes; to measure what sharing buys)")

    def __post_init__(self):
        check(self)


@dataclass(frozen=True)
class ModelCommand:
    """The arguments of `coordinator maze`, `trace` and `evaluate`, checked: the spec of the
    model flags and --maze, the tokens' Positions inside its maze, and the command's own."""

    spec: RunSpec
    left: int = 0
    right: int = 0
    json: bool = False
    check: bool = False  # maze --check
    genome: str | None = None  # trace, evaluate
    init: tuple[float, ...] | None = None  # trace --init
    arrangements: str | None = None  # evaluate


def _model_command(args, maze_flag: str | None = None) -> ModelCommand:
    """The model flags and --maze (or `maze_flag` for it) as a spec, and --left/--right inside its maze."""
    spec = model_spec(args) if maze_flag is None else spec_from_flags(args, MODEL, maze=maze_flag)
    maze = spec.maze.load()
    for name in ("left", "right"):
        check_position(maze, name, getattr(args, name, 0))
    init = getattr(args, "init", None)
    return ModelCommand(spec, getattr(args, "left", 0), getattr(args, "right", 0), args.json, getattr(args, "check", False),
                        getattr(args, "genome", None), None if init is None else tuple(float(x) for x in init),
                        getattr(args, "arrangements", None))


def validate_maze(args) -> ModelCommand:
    if args.file is not None and args.maze is not None:
        raise CLIError("give the maze once: as NAME|FILE or as --maze NAME|FILE, not both")
    if args.check and (args.left or args.right):
        raise CLIError("--check places the tokens itself: it takes no --left or --right")
    return _model_command(args, args.file)


@dataclass(frozen=True)
class BenchCommand:
    """`coordinator bench`'s arguments, checked."""

    settings: BenchSettings
    run: str | None = None  # a run directory: its own last population
    json: bool = False


def validate_bench(args) -> BenchCommand:
    return BenchCommand(settings_from_args(BenchSettings, args), args.run, args.json)


def cmd_maze(c: ModelCommand) -> int:
    maze = c.spec.maze.load()
    if c.check:
        return maze_check(maze, c.json)
    if c.json:
        print(json.dumps(maze.to_json(c.left, c.right)))
    else:
        print("\n".join(maze.render(c.left, c.right)))
        print(RENDER_LEGEND.replace(", * the path", ""))
    return 0


def maze_check(maze, as_json: bool) -> int:
    """`coordinator maze FILE --check`: the paper's statements about the maze (docs/MODEL.md section 10)."""

    checks = check_maze(maze)
    if as_json:
        print(json.dumps([c.to_json() for c in checks]))
    else:
        for c in checks:
            print(f"{'[ok]  ' if c.holds else '[FAIL]'} {c.id}: {c.statement} ({c.detail})")
        print(f"{sum(c.holds for c in checks)} of {len(checks)} statements hold")
    return 0 if all(c.holds for c in checks) else 1


def _genome_in_maze(c: ModelCommand):
    """(run spec, its maze, the genome) a model command is given."""
    return c.spec, c.spec.maze.load(), load_genome_arg(c.genome)


def cmd_trace(c: ModelCommand) -> int:
    from common.model.evaluate import trace_episode

    spec, maze, g = _genome_in_maze(c)
    t = trace_episode(g, c.left, c.right, None if c.init is None else np.array(c.init), maze, spec.model)
    if c.json:
        print(json.dumps(t))
        return 0
    for row in maze.render(c.left, c.right, path=[tuple(p) for p in t["positions"]]):
        print(row)
    print(RENDER_LEGEND)
    print(f"judgment {t['judgment']}, {t['steps']} steps, {t['crashes']} crashes, "
          f"perceived L={t['perceived']['L']} R={t['perceived']['R']}")
    return 0


def cmd_evaluate(c: ModelCommand) -> int:
    from common.model.evaluate import check_arrangements, evaluate_population

    spec, maze, g = _genome_in_maze(c)
    try:
        arr = json.loads(Path(c.arrangements).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CLIError(f"cannot read {c.arrangements}: {exc.strerror}") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise CLIError(f"{c.arrangements} is not JSON: {exc}") from None
    try:
        arr = check_arrangements(arr, maze.positions)
    except ValueError as exc:
        raise CLIError(f"{c.arrangements}: {exc}") from None
    try:
        scores, _ = evaluate_population(g[None, :], arr, maze, spec.model)
    except ValueError as exc:  # e.g. no arrangement of task 1 or 2 at all
        raise CLIError(f"{c.arrangements}: {exc}") from None
    s = {"task1": int(scores[0, 0]), "task2": int(scores[0, 1]), "task3": int(scores[0, 2]), "total": int(scores[0, 3])}
    print(json.dumps(s) if c.json else "  ".join(f"{k} {v}" for k, v in s.items()))
    return 0


def cmd_bench(c: BenchCommand) -> int:
    st = c.settings
    if c.run is not None:
        try:
            res = bench_run(c.run, share=not st.no_share, cores=st.cores)
        except RunDirError as exc:
            raise CLIError(str(exc)) from None
        if c.json:
            print(json.dumps({k: res[k] for k in ("agent_steps_per_s_1core", "agent_steps_per_s_all", "cores",
                                                  "generation", "genomes", "agent_steps", "simulated_steps")}))
        else:
            print(f"machine: {res['machine']}")
            print(f"workload: {res['workload']}")
            print(f"1 core : {res['agent_steps_per_s_1core'] / 1e6:8.2f} M agent-steps/s (K_run; "
                  f"{100 * res['simulated_steps'] / max(1, res['agent_steps']):.0f} % of them simulated)")
            print(f"{res['cores']} cores: {res['agent_steps_per_s_all'] / 1e6:8.2f} M agent-steps/s (threads of one "
                  f"process: the most a run's pool can deliver here)")
        return 0
    res = bench_kernel(seconds=st.seconds, cores=st.cores, share=not st.no_share)
    if c.json:
        print(json.dumps({k: res[k] for k in ("agent_steps_per_s_1core", "agent_steps_per_s_all", "cores",
                                              "simulated_steps_per_s_1core", "simulated_fraction")}))
    else:
        print(f"machine: {res['machine']}")
        print(f"workload: {res['workload']}")
        shared = ("every episode alone" if st.no_share else
                  f"{res['simulated_steps_per_s_1core'] / 1e6:.2f} M simulated: the trials share their steps before "
                  f"a token is in view")
        print(f"1 core : {res['agent_steps_per_s_1core'] / 1e6:8.2f} M agent-steps/s ({shared})")
        print(f"{res['cores']} cores: {res['agent_steps_per_s_all'] / 1e6:8.2f} M agent-steps/s")
    return 0


def add_commands(sub) -> None:
    m = sub.add_parser("maze", help="print the maze (and token cells), or --check it against the paper",
                       description="Print a maze (NAME or FILE, or --maze NAME|FILE; default: a new run's maze) with the "
                                   "tokens at --left/--right, or with --check test the paper's six statements "
                                   "about the maze's geometry (docs/MODEL.md section 10). Exit status: 0; "
                                   "with --check 0 when all six hold and 1 when some fail; 2 for a bad file "
                                   "or argument.")
    m.add_argument("file", nargs="?", default=None, metavar="NAME|FILE",
                   help="a shipped maze's name or a maze file (the same as --maze; default: a new run's maze)")
    m.add_argument("--left", type=positions_arg, default=0, help="token L Position")
    m.add_argument("--right", type=positions_arg, default=0, help="token R Position")
    m.add_argument("--check", action="store_true",
                   help="check the paper's statements about the maze: one line each, then 'N of 6 "
                        "statements hold'; exit 0 when all hold, 1 when some fail")
    m.add_argument("--json", action="store_true", help="JSON output (with --check: a list of the checks)")
    add_spec_flags(m, ("maze",))
    m.set_defaults(value_of=validate_maze, main=cmd_maze)

    t = sub.add_parser("trace", help="run one episode in-process and show it")
    t.add_argument("--genome", required=True, help="genome .npz")
    t.add_argument("--left", type=positions_arg, default=0, help="token L Position")
    t.add_argument("--right", type=positions_arg, default=0, help="token R Position")
    t.add_argument("--init", type=_init_arg, default=None, metavar="x1,...,x12", help="initial inputs")
    t.add_argument("--json", action="store_true")
    add_spec_flags(t, MODEL)
    t.set_defaults(value_of=_model_command, main=cmd_trace)

    e = sub.add_parser("evaluate", help="score one genome on given arrangements")
    e.add_argument("--genome", required=True)
    e.add_argument("--arrangements", required=True, metavar="A.json")
    e.add_argument("--json", action="store_true")
    add_spec_flags(e, MODEL)
    e.set_defaults(value_of=_model_command, main=cmd_evaluate)

    b = sub.add_parser("bench", help="time the kernel on one core and on all cores, or on a run's own population")
    b.add_argument("--json", action="store_true")
    b.add_argument("--run", metavar="RUN_DIR", default=None,
                   help="the kernel on one core on this run's last checkpointed population, its maze and "
                        "arrangements (K_run, docs/PERFORMANCE.md)")
    add_flags(b, BenchSettings)
    b.set_defaults(value_of=validate_bench, main=cmd_bench)
