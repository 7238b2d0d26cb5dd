"""`coordinator run`: the GA loop around the ask/tell object, evaluated by the worker pool."""
from __future__ import annotations

import json
import logging
import os
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from common.evaluate import ModelParams
from common.messages import WorkItem
from common.zconfig import make_config

from .ga import GA, GAState
from .local import start_workers, stop_workers
from .pool import Batch, ChunkPolicy, WorkQueue
from .rundir import RunConfig, RunDir
from .server import PoolServer

log = logging.getLogger("coordinator")


class Writer:
    """Run-directory writes in order on one background thread, so the pool keeps serving the
    next generation while this one's files are written.  `flush()` waits for them."""

    def __init__(self):
        import queue
        import threading

        self.q: "queue.Queue" = queue.Queue()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._loop, daemon=True, name="rundir-writer")
        self.thread.start()

    def _loop(self):
        while True:
            job = self.q.get()
            if job is None:
                self.q.task_done()
                return
            try:
                if self.error is None:
                    job()
            except BaseException as exc:  # reported by flush()
                self.error = exc
            finally:
                self.q.task_done()

    def submit(self, fn, *args, **kw):
        if self.error is not None:
            raise self.error
        self.q.put(lambda: fn(*args, **kw))

    def flush(self):
        self.q.join()
        if self.error is not None:
            raise self.error

    def close(self):
        self.q.put(None)
        self.thread.join()


@dataclass
class Transport:
    """How the coordinator reaches its workers (does not change results)."""

    workers: int = -1  # local worker processes (-1: one per core; 0: none, wait for external ones)
    listen: list = field(default_factory=list)  # default: a free loopback port, as a router
    connect: list = field(default_factory=list)  # join an existing Zenoh network instead
    mode: str | None = None
    zenoh_config: str | None = None
    namespace: str = "tmaze"
    target_item_s: float = 0.25  # compute time wanted per work item

    def local_workers(self) -> int:
        return (os.cpu_count() or 1) if self.workers < 0 else self.workers

    def session_config(self) -> tuple[zenoh.Config, list[str]]:
        """The coordinator's Zenoh config and the endpoints local workers should connect to."""
        from common.zconfig import free_port

        listen, connect, mode = list(self.listen), list(self.connect), self.mode
        if not listen and not connect and not self.zenoh_config:
            listen = [f"tcp/127.0.0.1:{free_port()}"]
        if mode is None and not (self.zenoh_config and not listen and not connect):
            mode = "client" if connect and not listen else "router"  # else: the file decides
        cfg = make_config(mode=mode, listen=listen, connect=connect, config_file=self.zenoh_config)
        worker_eps = connect if connect else [ep.replace("0.0.0.0", "127.0.0.1") for ep in listen]
        return cfg, worker_eps


class Display:
    """Progress line (tty), JSON lines (--jsonl), or nothing (--quiet)."""

    def __init__(self, quiet: bool, jsonl: bool, total: int):
        self.quiet, self.jsonl, self.total = quiet, jsonl, total
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.first_gen = None

    def generation(self, rec: dict) -> None:
        if self.jsonl:
            print(json.dumps(rec), flush=True)
        if self.quiet:
            return
        if self.first_gen is None:
            self.first_gen = rec["generation"]
        done = rec["generation"] - self.first_gen + 1
        el = time.monotonic() - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (self.total - rec["generation"]) / rate if rate > 0 else float("nan")
        line = (f"gen {rec['generation']}/{self.total}  best {rec['best_total']}  mean {rec['mean_total']:.1f}  "
                f"{rate:.2f} gen/s  {rec['workers']} workers  ETA {_fmt(eta)}")
        if self.tty:
            print("\r" + line.ljust(100), end="", file=sys.stderr, flush=True)
        elif rec["generation"] % 50 == 0 or rec["generation"] == self.total or done == 1:
            print(line, file=sys.stderr, flush=True)

    def close(self):
        if self.tty and not self.quiet:
            print(file=sys.stderr)


def _fmt(s: float) -> str:
    if not np.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


@contextmanager
def open_pool(transport: Transport, job: str, events=None, log_path: Path | None = None):
    """A Zenoh session, a PoolServer for `job` and the local workers; all closed on exit."""
    from common.warmup import warm_kernel

    warm_kernel()  # compile once into the on-disk cache before the workers load it
    zcfg, worker_eps = transport.session_config()
    import threading

    opened = threading.Event()

    def warn_unopened():  # zenoh.open waits for ever for a router that refuses or is absent
        while not opened.wait(10.0):
            log.warning("still waiting to reach the Zenoh network at %s (check endpoints, TLS, credentials)",
                        ", ".join(transport.connect) or "the configured endpoints")

    threading.Thread(target=warn_unopened, daemon=True).start()
    with zenoh.open(zcfg) as session:
        opened.set()
        server = PoolServer(session, transport.namespace, job, WorkQueue(ChunkPolicy(target_s=transport.target_item_s)),
                            events=events)
        procs = None
        try:
            procs = start_workers(transport.local_workers(), worker_eps, transport.namespace,
                                  transport.zenoh_config, log_path=log_path)
            if events:
                events("pool", job=job, local_workers=transport.local_workers(), endpoints=worker_eps)
            yield server
        finally:
            server.close()  # parked requests get "no work" first, so workers stop at once
            stop_workers(procs)


def evaluate_generation(server: PoolServer, job: str, gen: int, population: np.ndarray, arrangements: dict,
                        params: ModelParams, maze_text: str | None, progress=None) -> np.ndarray:
    """Scores (N, 4) of one generation, computed by the pool."""
    n = len(population)
    scores = np.full((n, 4), np.iinfo(np.int64).min, dtype=np.int64)

    def make(item_id, start, count):
        return WorkItem(job=job, item=item_id, kind="ga", genomes=population[start:start + count],
                        params=params, maze=maze_text, generation=gen, arrangements=arrangements).encode()

    def absorb(start, count, res):
        scores[start:start + count] = res.scores

    def check(res, start, count):
        if res.kind != "ga" or res.generation != gen or len(res.scores) != count:
            return "result does not fit its item"
        return None

    server.queue.start(Batch(gen, n, make, absorb, check))
    server.wait_batch(progress=progress)
    return scores


def run(cfg: RunConfig, transport: Transport, out: Path = Path("runs"), resume: Path | None = None,
        quiet: bool = False, jsonl: bool = False, stop_after: int | None = None) -> dict:
    """Run (or resume) the GA; returns the summary."""
    if resume is not None:
        rd = RunDir.open(resume)
        cfg = rd.cfg
        gen, population = rd.load_checkpoint()
        rd.truncate_rows("history.csv", gen)
        rd.truncate_rows("timing.csv", gen)
        rd.event("resumed", generation=gen)
    else:
        rd = RunDir.create(out, cfg, runtime=asdict(transport))
        gen, population = None, None
        rd.event("started", config=asdict(cfg))
    ga = GA(cfg.seed, cfg.population, cfg.elites, cfg.mutation, cfg.init_weight, cfg.init_eta, cfg.trials,
            positions=30 if cfg.maze is None else _positions(rd.maze_text))
    state = ga.init() if gen is None else GAState(gen, population)
    if gen is None:
        rd.save_checkpoint(state.generation, state.population)
    params = ModelParams(beta=cfg.beta, mu=cfg.mu, t_max=cfg.t_max, trials=cfg.trials)

    job = f"{cfg.name}-{cfg.seed}-{uuid.uuid4().hex[:8]}"
    display = Display(quiet, jsonl, cfg.generations)
    t_run = time.monotonic()
    total_steps = 0
    eval_wall = 0.0
    gens_done = 0
    max_workers = 0
    writer = Writer()
    with open_pool(transport, job, events=lambda kind, **kw: rd.event(kind, **kw),
                   log_path=rd.path / "workers.log") as server:
        queue = server.queue
        try:
            while state.generation <= cfg.generations:
                g = state.generation
                t0 = time.monotonic()
                req0, steps0 = queue.stats.requeued, queue.stats.agent_steps
                pop, arr = ga.ask(state)
                scores = evaluate_generation(server, job, g, pop, arr, params, rd.maze_text)
                wall = time.monotonic() - t0
                eval_wall += wall
                nxt, order = ga.tell(state, scores[:, 3])
                best = order[0]
                steps = queue.stats.agent_steps - steps0
                total_steps += steps
                rec = {"generation": g, "best_task1": int(scores[best, 0]), "best_task2": int(scores[best, 1]),
                       "best_task3": int(scores[best, 2]), "best_total": int(scores[best, 3]),
                       "mean_total": float(np.mean(scores[:, 3])), "median_total": float(np.median(scores[:, 3])),
                       "agent_steps": int(steps)}
                workers = len(server.alive)
                max_workers = max(max_workers, workers)
                # files of generation g, in order, in the background: best, history, timing, checkpoint
                writer.submit(rd.save_best, g, pop[best].copy(), scores[best].copy())
                writer.submit(rd.append, "history.csv", [rec["generation"], rec["best_task1"], rec["best_task2"],
                                                         rec["best_task3"], rec["best_total"], f"{rec['mean_total']:.4f}",
                                                         f"{rec['median_total']:.1f}", rec["agent_steps"]])
                writer.submit(rd.append, "timing.csv", [g, f"{wall:.4f}", f"{steps / wall:.0f}" if wall > 0 else "0",
                                                        workers, queue.stats.items, queue.stats.requeued - req0])
                state = nxt
                writer.submit(rd.save_checkpoint, state.generation, state.population)
                gens_done += 1
                display.generation({**rec, "wall_s": round(wall, 4), "workers": workers})
                if stop_after is not None and gens_done >= stop_after:
                    break
        finally:
            display.close()
            writer.flush()
            writer.close()
    wall = time.monotonic() - t_run
    summary = {"run_dir": str(rd.path), "generations": gens_done, "last_generation": state.generation - 1,
               "agent_steps": int(total_steps), "wall_s": round(wall, 3),
               "agent_steps_per_s": round(total_steps / wall) if wall > 0 else 0,
               "workers": max_workers, "items": queue.stats.items, "items_requeued": queue.stats.requeued,
               "duplicates": queue.stats.duplicates, "ignored_results": queue.stats.ignored,
               "bad_messages": server.bad_messages, "coordinator_cpu_s": round(_cpu_s(), 3),
               "worker_compute_s": round(queue.stats.compute_s, 3), "eval_wall_s": round(eval_wall, 3)}
    rd.event("finished" if state.generation > cfg.generations else "stopped", **summary)
    return summary


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _positions(maze_text: str) -> int:
    from common.maze import parse_maze

    return parse_maze(maze_text).positions
