"""`coordinator sweep ...` and `coordinator analyze RUN_DIR`: the paper's results section."""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .analysis import LEVELS, Runner, sweep_basin, sweep_default, sweep_single, sweep_task3


class Progress:
    """A progress line with ETA on stderr (one line per sweep when not a terminal)."""

    def __init__(self, quiet: bool = False):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.label = None
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, label: str, done: int, total: int) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if label != self.label:
            self.label, self.t0 = label, now
        if now - self.last < 0.2 and done < total:
            return
        self.last = now
        el = now - self.t0
        eta = el / done * (total - done) if done else float("nan")
        line = f"{label}: {done:,}/{total:,} episodes  {100 * done / max(1, total):5.1f}%  ETA {eta:5.0f} s"
        if self.tty:
            print("\r" + line.ljust(80), end="" if done < total else "\n", file=sys.stderr, flush=True)
        elif done >= total:
            print(line, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------ inputs

def _agents_of_run(run_dir: Path, gens: list[int] | None) -> dict[str, tuple[int, np.ndarray]]:
    from common.genome import GenomeError, load_genome

    from .cli import CLIError

    best = sorted((run_dir / "best").glob("gen_*.npz"))
    if not best:
        raise CLIError(f"{run_dir} has no best genomes (best/gen_*.npz)")
    last = int(best[-1].stem.split("_")[1])
    if not gens:
        gens = [min(100, max(1, last // 10)), last]  # Agent 1: generation 100 (or the first tenth)
    out = {}
    for k, g in enumerate(gens, 1):
        f = run_dir / "best" / f"gen_{g:05d}.npz"
        if not f.exists():
            raise CLIError(f"{run_dir} has no best genome of generation {g}")
        try:
            out[f"Agent {k} (gen {g})"] = (g, load_genome(f))
        except GenomeError as exc:
            raise CLIError(str(exc)) from None
    return out


def _genomes(args) -> tuple[dict[str, np.ndarray], Path | None]:
    from common.genome import GenomeError, load_genome

    from .cli import CLIError

    run_dir = Path(args.run) if getattr(args, "run", None) else None
    if run_dir is not None:
        agents = _agents_of_run(run_dir, getattr(args, "agents", None))
        return {k: v[1] for k, v in agents.items()}, run_dir
    if not args.genome:
        raise CLIError("give --genome FILE.npz (repeatable) or --run RUN_DIR")
    out = {}
    for f in args.genome:
        try:
            out[Path(f).stem] = load_genome(f)
        except GenomeError as exc:
            raise CLIError(str(exc)) from None
    return out, None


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
        return [int(x) for x in v.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--agents needs generation numbers like 100,1500, got {v!r}") from None


@contextmanager
def _runner(args, genomes: dict[str, np.ndarray], out: Path):
    """A Runner on the pool (or in-process with --in-process)."""
    from common.keys import check_ns

    from .run import Transport, open_pool

    g = np.stack(list(genomes.values()))
    progress = Progress(args.quiet)
    cache = out / ".cache"
    if args.in_process:
        yield Runner(g, args.seed, cache_dir=cache, progress=progress)
        return
    tr = Transport(workers=-1 if args.workers is None else args.workers, listen=args.listen,
                   connect=args.connect, mode=args.mode, zenoh_config=args.zenoh_config,
                   namespace=args.namespace or "tmaze")
    check_ns(tr.namespace)
    if tr.connect and args.workers is None:
        tr.workers = 0  # join the pool that is already there
    with open_pool(tr, f"sweep-{uuid.uuid4().hex[:8]}", log_path=out / "workers.log") as server:
        yield Runner(g, args.seed, cache_dir=cache, server=server, progress=progress)


def _write_csv(path: Path, header: list[str], rows) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


# ------------------------------------------------------------------------------ sweeps

def run_default(r: Runner, names: list[str], levels, episodes: int, out: Path) -> dict:
    from .figures import fig5_default

    p = {n: sweep_default(r, k, levels, episodes) for k, n in enumerate(names)}
    _write_csv(out / "default.csv", ["agent", "noise", "p_none", "p_left", "p_right"],
               [[n, e, *map(float, p[n][i])] for n in names for i, e in enumerate(levels)])
    fig5_default(p, np.array(levels), out)
    return p


def run_single(r: Runner, names, levels, episodes, out: Path, positions: int = 30) -> dict:
    from .figures import fig6_single

    p = {n: sweep_single(r, k, levels, episodes, positions) for k, n in enumerate(names)}
    _write_csv(out / "single.csv", ["agent", "task", "noise", "position", "p_none", "p_left", "p_right"],
               [[n, t + 1, e, pos + 1, *map(float, p[n][t, i, pos])] for n in names for t in range(2)
                for i, e in enumerate(levels) for pos in range(positions)])
    fig6_single(p, np.array(levels), out)
    return p


def run_task3(r: Runner, names, levels, episodes, out: Path, positions: int = 30) -> dict:
    from .figures import choice_curve, fig7_task3, fig9_choice

    p = {n: sweep_task3(r, k, levels, episodes, positions) for k, n in enumerate(names)}
    np.savez(out / "task3.npz", levels=np.array(levels), agents=np.array(names),
             **{f"p_{k}": p[n] for k, n in enumerate(names)})
    rows = []
    for n in names:
        d, pr = choice_curve(p[n])
        rows += [[n, e, int(dd), float(pr[i, m])] for i, e in enumerate(levels) for m, dd in enumerate(d)]
    _write_csv(out / "choice.csv", ["agent", "noise", "d", "p_right"], rows)
    fig7_task3(p, np.array(levels), out)
    fig9_choice(p, np.array(levels), out)
    return p


def run_basins(r: Runner, specs: list[tuple[int, str, int, int, int]], inputs, grid, out: Path) -> list[dict]:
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


def cmd_sweep(args) -> int:
    from .cli import CLIError
    from .server import PoolError

    genomes, run_dir = _genomes(args)
    out = Path(args.out) if args.out else (run_dir / "analysis" if run_dir else Path("analysis"))
    out.mkdir(parents=True, exist_ok=True)
    names = list(genomes)
    try:
        with _runner(args, genomes, out) as r:
            if args.kind == "default":
                run_default(r, names, args.levels, args.episodes, out)
            elif args.kind == "single":
                run_single(r, names, args.levels, args.episodes, out)
            elif args.kind == "task3":
                run_task3(r, names, args.levels, args.episodes, out)
            else:
                if args.task is None:
                    raise CLIError("sweep basin needs --task 1, 2 or 3")
                specs = [(k, f"{n}: task {args.task}", args.task, args.left, args.right) for k, n in enumerate(names)]
                run_basins(r, specs, args.inputs, args.grid, out)
    except (ValueError, PoolError) as exc:
        raise CLIError(str(exc)) from None
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_analyze(args) -> int:
    from common.evaluate import trace_episode
    from common.maze import default_maze

    from .cli import CLIError
    from .figures import choice_curve, fig3_history, fig4_traces
    from .report import write_report
    from .rundir import read_history

    run_dir = Path(args.run)
    if not (run_dir / "history.csv").exists():
        raise CLIError(f"{run_dir} is not a run directory (no history.csv)")
    agents = _agents_of_run(run_dir, args.agents)
    names = list(agents)
    genomes = {n: agents[n][1] for n in names}
    out = Path(args.out) if args.out else run_dir / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    levels = args.levels
    t0 = time.monotonic()
    history = read_history(run_dir / "history.csv")
    figs = [("Fig. 3: score of the best individual of each generation (tasks 1-3 and total).",
             fig3_history(history, out, agents={n: agents[n][0] for n in names})[0])]
    maze = default_maze()
    conds = {"default": (0, 0), "task 1 (L@10)": (10, 0), "task 2 (R@10)": (0, 10), "task 3 (L@10, R@20)": (10, 20)}
    traces = {}
    for n in names:
        traces[n] = {}
        for label, (pl, pr) in conds.items():
            t = trace_episode(genomes[n], pl, pr)
            t["token_cells"] = {"L": maze.token_cells("L", pl), "R": maze.token_cells("R", pr)}
            traces[n][label] = t
    (out / "traces.json").write_text(json.dumps(traces))
    figs.append(("Fig. 4: trajectories and the three motor outputs, default condition and one arrangement of each task.",
                 fig4_traces(traces, maze.grid, out)[0]))
    from .server import PoolError

    try:
        pd, ps, p3, episodes, steps = _analyze_sweeps(args, genomes, names, levels, out, figs)
    except PoolError as exc:
        raise CLIError(str(exc)) from None
    numbers = []
    hi = len(levels) - 1
    _report_numbers(numbers, names, levels, hi, pd, ps, p3)
    wall = time.monotonic() - t0
    numbers.append(("episodes simulated for this report", f"{episodes:,} ({steps:,} agent-steps) in {wall:.0f} s"))
    page = write_report(out, figs, numbers, title=f"T-maze analysis of {run_dir.name}",
                        notes=f"Run directory {run_dir}. Agents: {', '.join(names)}. Noise levels {levels}, "
                              f"{args.episodes} episodes per noisy setting, seed {args.seed}.")
    print(f"wrote {page}", file=sys.stderr)
    return 0


def _analyze_sweeps(args, genomes, names, levels, out, figs):
    with _runner(args, genomes, out) as r:
        pd = run_default(r, names, levels, args.episodes, out)
        figs.append(("Fig. 5: judgment probabilities in the default condition (no token) against noise.",
                     out / "fig5_default.png"))
        ps = run_single(r, names, levels, args.episodes, out)
        figs.append(("Fig. 6: judgments in tasks 1 and 2 at every Position, without and with noise.",
                     out / "fig6_single.png"))
        p3 = run_task3(r, names, levels, args.episodes, out)
        figs.append(("Fig. 7: judgment probabilities in task 3 for every pair of Positions, without and with noise.",
                     out / "fig7_task3.png"))
        specs = []
        for k, n in enumerate(names):
            if k == 0:  # the paper's Agent 1 basins
                specs += [(k, f"{n}: task 1, L@7", 1, 7, 0), (k, f"{n}: task 1, L@15", 1, 15, 0),
                          (k, f"{n}: task 2, R@27", 2, 0, 27)]
                specs += [(k, f"{n}: task 3, L@{a} R@{b}", 3, a, b) for a, b in ((25, 30), (23, 28), (9, 22), (21, 30))]
            else:
                specs += [(k, f"{n}: task 1, L@15", 1, 15, 0)]
        run_basins(r, specs, args.inputs, args.grid, out)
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


def add_analysis_commands(sub) -> None:
    from common.zconfig import add_zenoh_args

    def common(p):
        p.add_argument("--episodes", type=int, default=100, help="episodes per noisy setting (default: 100)")
        p.add_argument("--levels", type=_levels, default=LEVELS, help="noise levels (default: 0,0.1,...,0.5)")
        p.add_argument("--seed", type=int, default=0, help="seed of the noise (default: 0)")
        p.add_argument("--out", help="output directory (default: RUN_DIR/analysis or ./analysis)")
        p.add_argument("--workers", type=int, default=None,
                       help="local worker processes (default: one per core, or none with --connect)")
        p.add_argument("--in-process", action="store_true", help="compute here, without Zenoh (for small sweeps)")
        p.add_argument("--quiet", action="store_true")
        p.add_argument("--inputs", type=lambda v: tuple(int(x) for x in v.split(",")), default=(0, 1),
                       help="basins: the two initial inputs varied (default: 0,1)")
        p.add_argument("--grid", type=int, default=41, help="basins: grid points per axis (default: 41)")
        add_zenoh_args(p)
        p.set_defaults(namespace=None)

    s = sub.add_parser("sweep", help="one analysis sweep through the worker pool")
    s.add_argument("kind", choices=("default", "single", "task3", "basin"))
    s.add_argument("--genome", action="append", default=[], help="genome .npz (repeatable)")
    s.add_argument("--run", help="a run directory: its Agent 1 and Agent 2")
    s.add_argument("--agents", type=_gens, default=None, help="generations of the agents of --run (e.g. 100,1500)")
    s.add_argument("--task", type=int, choices=(1, 2, 3), help="basin: task")
    s.add_argument("--left", type=int, default=15, help="basin: token L Position")
    s.add_argument("--right", type=int, default=15, help="basin: token R Position")
    common(s)
    s.set_defaults(func=cmd_sweep)

    a = sub.add_parser("analyze", help="every sweep and figure of the paper for a run, plus report.html")
    a.add_argument("run", metavar="RUN_DIR")
    a.add_argument("--agents", type=_gens, default=None, help="generations of the agents (default: 100 and the last)")
    common(a)
    a.set_defaults(func=cmd_analyze)
