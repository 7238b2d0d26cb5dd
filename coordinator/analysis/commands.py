"""`coordinator sweep ...` and `coordinator analyze RUN_DIR`: the paper's results section."""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from math import isqrt
from pathlib import Path
from types import MappingProxyType

import numpy as np

from common.model.genome import N_IN
from common.ops import write_csv
from common.settings import add_flags, check, setting, to_mapping
from common.wire.jobkey import KEY_FILE
from common.wire.tmaze import MAX_ITEM_EPISODES
from common.wire.zconfig import add_zenoh_args

from ..argcheck import limits, settings_from_args, validate_transport
from ..errors import CLIError, UsageError
from ..ga.rundir import RunDir, RunDirError, read_history
from ..model_commands import load_genome_arg, model_spec, positions_arg
from ..pool.server import PoolError
from ..pool.session import Transport, open_pool
from ..pool.settings import PoolSettings
from ..progress import Progress, eta_s, fmt_duration
from ..spec import MAX_GENERATIONS, GASettings, RunSpec, add_spec_flags, given_flat
from .sweeps import LEVELS, Sweeper, sweep_basin, sweep_default, sweep_single, sweep_task3

# A sweep holds the initial inputs and outcomes of all its episodes at once (about 150 bytes an
# episode, as on the wire): at most this many, some 1.5 GB.
MAX_SWEEP_EPISODES = 10 * MAX_ITEM_EPISODES


@dataclass(frozen=True)
class SweepSettings:
    """The sizes and the seed of `sweep` and `analyze`."""

    episodes: int = setting(100, "episodes per noisy setting", lo=1, hi=MAX_ITEM_EPISODES)
    seed: int = setting(0, "seed of the noise", lo=0, hi=limits(GASettings, "seed")[1])
    grid: int = setting(41, "basins: grid points per axis", lo=2, hi=isqrt(MAX_ITEM_EPISODES))

    def __post_init__(self):
        check(self)


class SweepProgress:
    """The current sweep's episodes and ETA on the one progress display (redrawn at most every
    0.2 s on a terminal, one line at each sweep's end otherwise); nothing with --quiet."""

    def __init__(self, quiet: bool = False, progress: Progress | None = None):
        self.progress = progress or Progress(quiet, tty_s=0.2, plain_s=math.inf)
        self.label = None
        self.t0 = self.progress.clock()
        self.done = self.total = 0

    def eta(self) -> float | None:
        return eta_s(self.t0, 0, self.done, self.total, self.progress.clock())

    def __call__(self, label: str, done: int, total: int) -> None:
        if label != self.label:
            self.label, self.t0 = label, self.progress.clock()
        self.done, self.total = done, total
        final = done >= total
        if self.progress.due(final):
            self.progress.show([f"{label}: {done:,}/{total:,} episodes  {100 * done / max(1, total):5.1f}%  "
                                f"ETA {fmt_duration(self.eta())}"], final=final)

    def close(self) -> None:
        self.progress.close()


# ------------------------------------------------------------------------------ inputs

def _open_run(run_dir: Path):
    try:
        return RunDir.open(run_dir)
    except RunDirError as exc:
        raise CLIError(str(exc)) from None


def _agents_of_run(rd, gens: list[int] | None) -> dict[str, tuple[int, np.ndarray]]:
    """{"Agent k (gen g)": (g, genome)}: by default Agent 1 of generation 100 (or the run's
    first tenth) and Agent 2 of the last generation."""

    done = rd.best_generations()
    if not done:
        raise CLIError(f"{rd.path} has no best genomes (best/gen_*.npz)")
    last = done[-1]
    if not gens:
        gens = [min(100, max(1, last // 10)), last]
    out = {}
    for k, g in enumerate(gens, 1):
        if g not in done:
            raise CLIError(f"{rd.path} has no best genome of generation {g}")
        out[f"Agent {k} (gen {g})"] = (g, load_genome_arg(rd.best_path(g)))
    return out


def _genomes(args) -> tuple[dict[str, np.ndarray], RunSpec, Path | None]:
    """The genomes to analyse, the spec they are analysed in, and the run directory if any:
    --run takes the run's agents in the run's own maze and parameters; --genome takes the
    model flags and --maze."""

    if getattr(args, "run", None):
        flags = given_flat(args, ("model", "maze"))
        if flags or args.genome:
            raise UsageError("--run analyses the run's agents in its own maze and parameters; drop "
                           + ", ".join(["--" + k.replace("_", "-") for k in flags] + (["--genome"] if args.genome else [])))
        rd = _open_run(Path(args.run))
        agents = _agents_of_run(rd, args.agents)
        return {k: v[1] for k, v in agents.items()}, rd.spec, rd.path
    if not args.genome:
        raise UsageError("give --genome FILE.npz (repeatable) or --run RUN_DIR")
    spec = model_spec(args)
    return {Path(f).stem: load_genome_arg(f) for f in args.genome}, spec, None


def _episodes_per_genome(kind: str, levels, episodes: int, positions: int, grid: int) -> int:
    """Episodes one genome costs in sweep `kind` (noiseless settings run once)."""
    per_setting = sum(1 if e == 0 else episodes for e in levels)
    return {"default": per_setting, "single": 2 * positions * per_setting,
            "task3": positions * positions * per_setting, "basin": grid * grid}[kind]


def _check_size(total: int) -> None:
    if total > MAX_SWEEP_EPISODES:
        raise UsageError(f"this asks for {total:,} episodes, more than {MAX_SWEEP_EPISODES:,} at once; "
                       "lower --episodes or --grid, or give fewer noise levels or genomes")


def _check_out(args, default: Path) -> Path:
    out = Path(args.out) if args.out else default
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    return out


@dataclass(frozen=True)
class SweepOptions:
    """What `sweep` and `analyze` share, checked: sizes, seed, noise levels, output directory,
    the basins' inputs and the pool."""

    sizes: SweepSettings  # episodes, seed, grid
    levels: tuple[float, ...]
    out: Path
    transport: Transport
    inputs: tuple[int, int] = (0, 1)  # basins: the two initial inputs varied
    in_process: bool = False
    quiet: bool = False


@dataclass(frozen=True)
class SweepCommand:
    """`coordinator sweep`'s arguments, checked: the genomes (by name) in the spec they are
    swept in, and the sweep's own."""

    options: SweepOptions
    genomes: MappingProxyType  # name -> genome (read-only arrays)
    spec: RunSpec
    run_dir: Path | None  # --run's
    kind: str
    task: int | None = None  # basin
    left: int = 15
    right: int = 15


@dataclass(frozen=True)
class AnalyzeCommand:
    """`coordinator analyze`'s arguments, checked: the run and its agents."""

    options: SweepOptions
    run: RunDir
    agents: MappingProxyType  # label -> (generation, genome)


def _frozen(genomes: dict) -> MappingProxyType:
    for g in genomes.values():
        (g[1] if isinstance(g, tuple) else g).flags.writeable = False
    return MappingProxyType(dict(genomes))


def _options(args, positions: int, default_out: Path) -> SweepOptions:
    """The options `sweep` and `analyze` share: sizes, seed, local workers, Zenoh flags."""

    st = settings_from_args(SweepSettings, args)
    for name in ("left", "right"):  # basins' tokens (sweep basin --left/--right)
        if getattr(args, name, 0) > positions:
            raise UsageError(f"--{name} {getattr(args, name)} is outside the maze's Positions 1..{positions}")
    workers = args.workers if args.workers is not None else (0 if args.connect else -1)  # --connect: join a pool
    tr = validate_transport(args, settings_from_args(PoolSettings, args, workers=workers))
    return SweepOptions(st, tuple(args.levels), _check_out(args, default_out), tr, tuple(args.inputs),
                        args.in_process, args.quiet)


def validate_sweep(args) -> SweepCommand:
    """Every argument of `coordinator sweep`, before anything is written (coordinator/argcheck.py)."""
    genomes, spec, run_dir = _genomes(args)
    positions = spec.maze.load().positions
    o = _options(args, positions, run_dir / "analysis" if run_dir else Path("analysis"))
    if args.kind == "basin" and args.task is None:
        raise UsageError("sweep basin needs --task 1, 2 or 3")
    s = o.sizes
    _check_size(len(genomes) * _episodes_per_genome(args.kind, o.levels, s.episodes, positions, s.grid))
    return SweepCommand(o, _frozen(genomes), spec, run_dir, args.kind, args.task, args.left, args.right)


def validate_analyze(args) -> AnalyzeCommand:
    """Every argument of `coordinator analyze`, before anything is written."""
    rd = _open_run(Path(args.run))
    agents = _agents_of_run(rd, args.agents)
    positions = rd.spec.maze.load().positions
    o = _options(args, positions, Path(args.run) / "analysis")
    s = o.sizes
    per = sum(_episodes_per_genome(k, o.levels, s.episodes, positions, s.grid) for k in ("default", "single", "task3"))
    basins = sum(max(left, right) <= positions for k in range(len(agents))
                 for _, left, right in (BASINS_AGENT1 if k == 0 else BASINS_OTHERS))
    _check_size(len(agents) * per + basins * s.grid * s.grid)
    return AnalyzeCommand(o, rd, _frozen(agents))


def write_settings(out: Path, spec: RunSpec, **extra) -> dict:
    """analysis.json: the maze and model parameters every number in `out` was computed with."""
    maze = spec.maze.load()
    rec = {"maze": {"name": spec.maze.name, "file": spec.maze.file, "positions": maze.positions,
                    "text": spec.maze.text}, "model": to_mapping(spec.model), **extra}
    (out / "analysis.json").write_text(json.dumps(rec, indent=2, default=str))
    return rec


def _levels(v: str) -> tuple[float, ...]:
    try:
        levels = tuple(float(x) for x in v.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--levels needs comma-separated numbers, got {v!r}") from None
    if not levels or any(not (0 <= e <= 0.5) for e in levels):
        raise argparse.ArgumentTypeError("noise levels must lie in 0..0.5")
    return levels


def _gens(v: str) -> list[int]:
    try:
        gens = [int(x) for x in v.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--agents needs generation numbers like 100,1500, got {v!r}") from None
    if any(not 1 <= g <= MAX_GENERATIONS for g in gens):
        raise argparse.ArgumentTypeError(f"generations lie in 1..{MAX_GENERATIONS}, got {v!r}")
    return gens


def _inputs(v: str) -> tuple[int, int]:
    try:
        inputs = tuple(int(x) for x in v.split(","))
    except ValueError:
        inputs = ()
    if len(inputs) != 2 or inputs[0] == inputs[1] or not all(0 <= i < N_IN for i in inputs):
        raise argparse.ArgumentTypeError(f"--inputs needs two different input indices in 0..{N_IN - 1}, got {v!r}")
    return inputs


@contextmanager
def _runner(o: SweepOptions, genomes, spec: RunSpec):
    """A Sweeper in `spec`'s maze and parameters, on the pool (or in-process with --in-process).
    Its cache (`out/.cache`, per condition) lets a stopped sweep started again compute only
    what is missing; a sweep that ends well removes it."""

    g = np.stack(list(genomes.values()))
    seed, out = o.sizes.seed, o.out
    progress = SweepProgress(o.quiet)
    cache = out / ".cache"

    def describe():
        return {"kind": "sweep", "name": f"{progress.label or 'sweep'}: {', '.join(genomes)}", "seed": seed,
                "done": progress.done, "total": progress.total, "unit": "episode", "eta_s": progress.eta()}

    try:
        if o.in_process:
            yield Sweeper(g, seed, spec, cache_dir=cache, progress=progress, names=list(genomes))
        else:
            with open_pool(o.transport, f"sweep-{uuid.uuid4().hex[:8]}", log_path=out / "workers.log",
                           describe=describe, key_file=out / KEY_FILE) as server:
                yield Sweeper(g, seed, spec, cache_dir=cache, server=server, progress=progress, names=list(genomes))
    finally:
        progress.close()  # a stopped sweep's line ended
    shutil.rmtree(cache, ignore_errors=True)


# ------------------------------------------------------------------------------ sweeps

def run_default(r: Sweeper, names: list[str], levels, episodes: int, out: Path) -> dict:
    from .figures import fig5_default

    p = {n: sweep_default(r, k, levels, episodes) for k, n in enumerate(names)}
    write_csv(out / "default.csv", ["agent", "noise", "p_none", "p_left", "p_right"],
              [[n, e, *map(float, p[n][i])] for n in names for i, e in enumerate(levels)])
    fig5_default(p, np.array(levels), out)
    return p


def run_single(r: Sweeper, names, levels, episodes, out: Path) -> dict:
    from .figures import fig6_single

    positions = r.positions
    p = {n: sweep_single(r, k, levels, episodes) for k, n in enumerate(names)}
    write_csv(out / "single.csv", ["agent", "task", "noise", "position", "p_none", "p_left", "p_right"],
              [[n, t + 1, e, pos + 1, *map(float, p[n][t, i, pos])] for n in names for t in range(2)
               for i, e in enumerate(levels) for pos in range(positions)])
    fig6_single(p, np.array(levels), out)
    return p


def run_task3(r: Sweeper, names, levels, episodes, out: Path) -> dict:
    from .figures import choice_curve, fig7_task3, fig9_choice

    p = {n: sweep_task3(r, k, levels, episodes) for k, n in enumerate(names)}
    np.savez(out / "task3.npz", levels=np.array(levels), agents=np.array(names),
             **{f"p_{k}": p[n] for k, n in enumerate(names)})
    rows = []
    for n in names:
        d, pr = choice_curve(p[n])
        rows += [[n, e, int(dd), float(pr[i, m])] for i, e in enumerate(levels) for m, dd in enumerate(d)]
    write_csv(out / "choice.csv", ["agent", "noise", "d", "p_right"], rows)
    fig7_task3(p, np.array(levels), out)
    fig9_choice(p, np.array(levels), out)
    return p


def run_basins(r: Sweeper, specs: list[tuple[int, str, int, int, int]], inputs, grid, out: Path) -> list[dict]:
    """specs: (genome index, title, task, left, right)."""
    from .figures import fig8_basins

    basins = []
    for g, title, task, left, right in specs:
        b = sweep_basin(r, g, task, left, right, inputs, grid)
        b["title"] = title
        basins.append(b)
    np.savez(out / "basins.npz", **{f"judgment_{k}": b["judgment"] for k, b in enumerate(basins)},
             e=basins[0]["e1"] if basins else np.zeros(0), titles=np.array([b["title"] for b in basins]))
    fig8_basins(basins, out)
    return basins


def cmd_sweep(c: SweepCommand) -> int:
    o, genomes, spec, run_dir = c.options, c.genomes, c.spec, c.run_dir
    out, levels, episodes = o.out, list(o.levels), o.sizes.episodes
    out.mkdir(parents=True, exist_ok=True)
    names = list(genomes)
    write_settings(out, spec, run=None if run_dir is None else str(run_dir), genomes=names, seed=o.sizes.seed,
                   sweep=c.kind, levels=levels, episodes=episodes)
    try:
        with _runner(o, genomes, spec) as r:
            if c.kind == "default":
                run_default(r, names, levels, episodes, out)
            elif c.kind == "single":
                run_single(r, names, levels, episodes, out)
            elif c.kind == "task3":
                run_task3(r, names, levels, episodes, out)
            else:
                specs = [(k, f"{n}: task {c.task}", c.task, c.left, c.right) for k, n in enumerate(names)]
                run_basins(r, specs, o.inputs, o.sizes.grid, out)
    except (ValueError, PoolError) as exc:
        raise CLIError(str(exc)) from None
    print(f"wrote {out}", file=sys.stderr)
    return 0


TRACES = {"default": (0, 0), "task 1": (10, 0), "task 2": (0, 10), "task 3": (10, 20)}  # Fig. 4
BASINS_AGENT1 = [(1, 7, 0), (1, 15, 0), (2, 0, 27), (3, 25, 30), (3, 23, 28), (3, 9, 22), (3, 21, 30)]  # Fig. 8
BASINS_OTHERS = [(1, 15, 0)]


def traces_of(genomes: dict, maze, params) -> dict:
    """Fig. 4's episodes of every agent, in `maze` with `params` (Positions beyond the maze's
    last are moved to its last)."""
    from common.model.evaluate import trace_episode

    traces = {}
    for n, g in genomes.items():
        traces[n] = {}
        for label, (pl, pr) in TRACES.items():
            pl, pr = min(pl, maze.positions), min(pr, maze.positions)
            tag = ", ".join(f"{t}@{p}" for t, p in (("L", pl), ("R", pr)) if p)
            t = trace_episode(g, pl, pr, maze=maze, params=params)
            t["token_cells"] = {"L": maze.token_cells("L", pl), "R": maze.token_cells("R", pr)}
            traces[n][f"{label} ({tag})" if tag else label] = t
    return traces


def cmd_analyze(c: AnalyzeCommand) -> int:
    from .figures import fig3_history, fig4_traces
    from .report import write_report

    o, rd, agents = c.options, c.run, c.agents
    run_dir, out, s = rd.path, o.out, o.sizes
    spec = rd.spec
    maze = spec.maze.load()
    names = list(agents)
    genomes = {n: agents[n][1] for n in names}
    out.mkdir(parents=True, exist_ok=True)
    levels = list(o.levels)
    settings = write_settings(out, spec, run=str(run_dir), agents={n: agents[n][0] for n in names},
                              seed=s.seed, levels=levels, episodes=s.episodes,
                              basin_inputs=list(o.inputs), basin_grid=s.grid)
    t0 = time.monotonic()
    history = read_history(run_dir / "history.csv")
    figs = [("Fig. 3: score of the best individual of each generation (tasks 1-3 and total).",
             fig3_history(history, out, agents={n: agents[n][0] for n in names})[0])]
    traces = traces_of(genomes, maze, spec.model)
    (out / "traces.json").write_text(json.dumps(traces))
    figs.append(("Fig. 4: trajectories and the three motor outputs, default condition and one arrangement of each task.",
                 fig4_traces(traces, maze.grid, out)[0]))
    try:
        pd, ps, p3, episodes, steps = _analyze_sweeps(o, genomes, spec, names, levels, figs)
    except PoolError as exc:
        raise CLIError(str(exc)) from None
    numbers = [("maze", f"{settings['maze']['name']} ({maze.shape[0]} x {maze.shape[1]} cells, "
                        f"{maze.positions} Positions)"),
               ("model parameters", ", ".join(f"{k} {v}" for k, v in settings["model"].items()))]
    hi = len(levels) - 1
    _report_numbers(numbers, names, levels, hi, pd, ps, p3)
    wall = time.monotonic() - t0
    numbers.append(("episodes simulated for this report", f"{episodes:,} ({steps:,} agent-steps) in {wall:.0f} s"))
    page = write_report(out, figs, numbers, title=f"T-maze analysis of {run_dir.name}",
                        notes=f"Run directory {run_dir}, analysed in its own maze ({settings['maze']['name']}) "
                              f"with its own model parameters (analysis.json). Agents: {', '.join(names)}. "
                              f"Noise levels {levels}, {s.episodes} episodes per noisy setting, seed {s.seed}.")
    print(f"wrote {page}", file=sys.stderr)
    return 0


def _analyze_sweeps(o: SweepOptions, genomes, spec, names, levels, figs):
    out, episodes = o.out, o.sizes.episodes
    with _runner(o, genomes, spec) as r:
        pd = run_default(r, names, levels, episodes, out)
        figs.append(("Fig. 5: judgment probabilities in the default condition (no token) against noise.",
                     out / "fig5_default.png"))
        ps = run_single(r, names, levels, episodes, out)
        figs.append(("Fig. 6: judgments in tasks 1 and 2 at every Position, without and with noise.",
                     out / "fig6_single.png"))
        p3 = run_task3(r, names, levels, episodes, out)
        figs.append(("Fig. 7: judgment probabilities in task 3 for every pair of Positions, without and with noise.",
                     out / "fig7_task3.png"))
        specs = []
        for k, n in enumerate(names):
            for task, left, right in (BASINS_AGENT1 if k == 0 else BASINS_OTHERS):
                if max(left, right) <= r.positions:
                    tag = ", ".join(f"{t}@{p}" for t, p in (("L", left), ("R", right)) if p)
                    specs.append((k, f"{n}: task {task}, {tag}", task, left, right))
        run_basins(r, specs, o.inputs, o.sizes.grid, out)
        figs.append(("Fig. 8: basins of judgment over two initial inputs (grey none, blue left, red right).",
                     out / "fig8_basins.png"))
        figs.append(("Fig. 9: choice response curves: P(right) in task 3 against d = Position(R) - Position(L).",
                     out / "fig9_choice.png"))
        return pd, ps, p3, r.episodes_run, r.agent_steps


def _report_numbers(numbers, names, levels, hi, pd, ps, p3):
    from .figures import choice_curve

    for n in names:
        numbers.append((f"{n}: P(right), default condition, noise 0 / {levels[hi]:g}",
                        f"{pd[n][0, 2]:.2f} / {pd[n][hi, 2]:.2f}"))
        correct = (ps[n][0, 0, :, 1].mean() + ps[n][1, 0, :, 2].mean()) / 2
        numbers.append((f"{n}: correct single-token judgments without noise (tasks 1, 2)",
                        f"{ps[n][0, 0, :, 1].mean():.2f}, {ps[n][1, 0, :, 2].mean():.2f} (mean {correct:.2f})"))
        d, pr = choice_curve(p3[n])
        cross = d[np.flatnonzero(np.diff(np.sign(pr[0] - 0.5)) != 0)]
        numbers.append((f"{n}: task 3 choice switches (P(right) crosses 0.5) between d and d + 1, d =",
                        ", ".join(str(int(x)) for x in cross[:8]) or "never"))
        numbers.append((f"{n}: task 3 P(left), P(right), P(none) without noise",
                        ", ".join(f"{v:.2f}" for v in p3[n][0].reshape(-1, 3).mean(axis=0)[[1, 2, 0]])))


def add_commands(sub) -> None:
    def common(p):
        add_flags(p, SweepSettings)
        p.add_argument("--levels", type=_levels, default=LEVELS, help="noise levels (default: 0,0.1,...,0.5)")
        p.add_argument("--out", help="output directory (default: RUN_DIR/analysis or ./analysis)")
        p.add_argument("--workers", type=int, default=None,
                       help="local worker processes (default: one per core, or none with --connect)")
        p.add_argument("--in-process", action="store_true", help="compute here, without Zenoh (for small sweeps)")
        p.add_argument("--quiet", action="store_true")
        p.add_argument("--inputs", type=_inputs, default=(0, 1),
                       help="basins: the two initial inputs varied (default: 0,1)")
        add_zenoh_args(p)

    s = sub.add_parser("sweep", help="one analysis sweep through the worker pool")
    s.add_argument("kind", choices=("default", "single", "task3", "basin"))
    s.add_argument("--genome", action="append", default=[], help="genome .npz (repeatable)")
    s.add_argument("--run", help="a run directory: its Agent 1 and Agent 2")
    s.add_argument("--agents", type=_gens, default=None, help="generations of the agents of --run (e.g. 100,1500)")
    s.add_argument("--task", type=int, choices=(1, 2, 3), help="basin: task")
    s.add_argument("--left", type=positions_arg, default=15, help="basin: token L Position")
    s.add_argument("--right", type=positions_arg, default=15, help="basin: token R Position")
    common(s)
    add_spec_flags(s, ("model", "maze"))
    s.set_defaults(value_of=validate_sweep, main=cmd_sweep)

    a = sub.add_parser("analyze", help="every sweep and figure of the paper for a run, plus report.html")
    a.add_argument("run", metavar="RUN_DIR")
    a.add_argument("--agents", type=_gens, default=None, help="generations of the agents (default: 100 and the last)")
    common(a)
    a.set_defaults(value_of=validate_analyze, main=cmd_analyze)
