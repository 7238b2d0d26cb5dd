"""`coordinator bench`: agent-steps per second of the kernel on a fixed, seeded workload."""
from __future__ import annotations

import multiprocessing as mp
import os
import platform
import time

import numpy as np

from common.model.constants import POSITIONS
from common.model.genome import random_genomes

from .ga.ga import GA
from .ga.rundir import RunDir

WORKLOAD = ("200 genomes (spec initial ranges, seed 7) x tasks 1-3 x 10 trials, gate applied, in the built-in "
            "maze stem5-climb53-pair (fixed across sittings, whatever a new run's maze)")


def _workload():
    rng = np.random.default_rng(7)
    g = random_genomes(rng, 200)
    arr = {"task1": rng.integers(1, POSITIONS + 1, 10), "task2": rng.integers(1, POSITIONS + 1, 10),
           "task3": rng.integers(1, POSITIONS + 1, (10, 2))}
    return g, arr


def _measure(seconds: float, share: bool = True) -> tuple[float, float]:
    """(agent-steps/s, the fraction of them simulated) of repeated evaluations for at least
    `seconds`: the best rate; episodes' steps count whether or not they shared a prefix."""
    from common.model.evaluate import score_population
    from common.model.warmup import warm_kernel

    warm_kernel()
    g, arr = _workload()
    score_population(g[:10], arr, share=share)
    best = None
    t_end = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        r = score_population(g, arr, share=share)
        dt = time.perf_counter() - t0
        rate = r.agent_steps / dt
        best = rate if best is None else max(best, rate)
        if time.perf_counter() > t_end:
            return best, r.simulated / r.agent_steps


def _measure_core(seconds, share, q):
    q.put(_measure(seconds, share)[0])


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def bench_kernel(seconds: float = 3.0, cores: int | None = None, share: bool = True) -> dict:
    """Best-of-repeats agent-steps/s on one core, then summed over `cores` processes at once."""
    cores = cores or os.cpu_count() or 1
    one, simulated = _measure(seconds, share)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_measure_core, args=(seconds, share, q)) for _ in range(cores)]
    for p in procs:
        p.start()
    rates = [q.get() for _ in procs]
    for p in procs:
        p.join()
    return {"agent_steps_per_s_1core": round(one), "agent_steps_per_s_all": round(sum(rates)),
            "simulated_steps_per_s_1core": round(one * simulated), "simulated_fraction": round(simulated, 4),
            "cores": cores, "machine": machine(), "workload": WORKLOAD}


def run_workload(run_dir, size: int = 50):
    """A run's last checkpointed population as the pool cuts it: (run dir, generation, items),
    each item (genomes, arrangements, maze arrays, model parameters) in the run's own maze,
    model parameters and arrangements (its generation's)."""
    from common.model.evaluate import maze_arrays


    rd = RunDir.open(run_dir)
    gen, pop = rd.load_checkpoint()
    spec = rd.spec
    maze = spec.maze.load()
    m = maze_arrays(maze if spec.maze.text is not None else None)
    ga = GA(spec.ga, maze.positions)
    items = [(np.ascontiguousarray(pop[s:s + size]), ga.arrangements_of(gen, s, min(size, len(pop) - s)), m, spec.model)
             for s in range(0, len(pop), size)]
    return rd, int(gen), items


def bench_run(run_dir, size: int = 50, repeats: int = 3, share: bool = True, cores: int | None = None) -> dict:
    """K_run: agent-steps/s of the kernel on one core on a run's last checkpointed population
    (`run_workload`), in items of `size` genomes as the pool cuts them (best of `repeats`); and
    the same population on `cores` threads of this one process at once (default: every core),
    the items taken in turn by whichever thread is free (as a worker's compute threads take an
    item's pieces): the most a run's pool could deliver on this machine."""
    from concurrent.futures import ThreadPoolExecutor

    from common.model.evaluate import score_population
    from common.model.warmup import warm_kernel

    rd, gen, items = run_workload(run_dir, size)
    warm_kernel()
    cores = cores or os.cpu_count() or 1

    def piece(k: int):
        g, arr, m, model = items[k]
        return score_population(g, arr, m, model, share=share)

    def once(pool) -> tuple[float, int, int]:
        t0 = time.perf_counter()
        parts = [piece(k) for k in range(len(items))] if pool is None else list(pool.map(piece, range(len(items))))
        return time.perf_counter() - t0, sum(r.agent_steps for r in parts), sum(r.simulated for r in parts)

    with ThreadPoolExecutor(cores) as many:
        best = best_all = 0.0
        for _ in range(repeats):
            dt, steps, simulated = once(None)
            best = max(best, steps / dt)
            dt, steps, _ = once(many)
            best_all = max(best_all, steps / dt)
    return {"agent_steps_per_s_1core": round(best), "agent_steps_per_s_all": round(best_all), "cores": cores,
            "run": str(rd.path), "generation": gen,
            "genomes": int(sum(len(g) for g, *_ in items)), "agent_steps": int(steps),
            "simulated_steps": int(simulated), "item_genomes": size,
            "machine": machine(),
            "workload": f"the checkpointed population of {rd.path.name} (generation {gen}), its maze "
                        f"({rd.spec.maze.name}) and arrangements, items of {size} genomes, best of {repeats}"}
