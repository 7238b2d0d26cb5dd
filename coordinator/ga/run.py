"""`coordinator run`: the GA loop around the ask/tell object, evaluated by the worker pool."""
from __future__ import annotations

import json
import logging
import math
import time
import uuid
from dataclasses import asdict
from pathlib import Path

import numpy as np

from common.wire.tmaze import GAWork

from ..inprocess import pool_client
from ..pool.client import PoolClient, Submission
from ..pool.session import Transport, open_pool
from ..progress import Progress, eta_s, fmt_duration
from ..spec import RunSpec
from .ga import GA, GAState
from .rundir import RunDir

log = logging.getLogger("coordinator")

# At most one checkpoint per CHECKPOINT_S seconds, and one whenever a run stops or ends: a
# checkpoint of the whole population every generation (a few ms of writing and fsync beside the
# workers) took about a tenth of a short generation's throughput.  After a crash, a resume
# repeats at most this much work, with the same results.
CHECKPOINT_S = 10.0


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


class Display:
    """A run's generation line on the one progress display (redrawn on a terminal, every 50
    generations and at the first and last otherwise), its JSON lines on stdout with --jsonl
    (data, not display: written with --quiet too)."""

    def __init__(self, quiet: bool, jsonl: bool, total: int, progress: Progress | None = None):
        self.quiet, self.jsonl, self.total = quiet, jsonl, total
        self.progress = progress or Progress(quiet, tty_s=0.0, plain_s=math.inf)
        self.t0 = self.progress.clock()
        self.first_gen = None

    def start(self, path: Path, endpoints: list[str], local: int) -> None:
        """Where the run writes, where its pool listens, and how to watch it: once, first."""
        if self.quiet:
            return
        where = ", ".join(endpoints) or "the configured endpoints"
        self.progress.show([f"run {path}: pool at {where}, {local} local workers; "
                            f"`coordinator status {path}` shows it"], final=True)

    def generation(self, rec: dict) -> None:
        if self.jsonl:
            print(json.dumps(rec), flush=True)
        if self.quiet:
            return
        g = rec["generation"]
        now = self.progress.clock()
        if self.first_gen is None:  # the pace counts from the first generation's end: not the workers' start
            self.first_gen, self.t0 = g, now
        done = g - self.first_gen
        el = now - self.t0
        rate = f"{done / el:.2f} gen/s" if done and el > 0 else "- gen/s"
        eta = eta_s(self.t0, self.first_gen, g, self.total, now)
        line = (f"gen {g}/{self.total}  best {rec['best_total']}  mean {rec['mean_total']:.1f}  "
                f"{rate}  {rec['workers']} workers  ETA {fmt_duration(eta)}")
        self.progress.show([line], force=g % 50 == 0 or g == self.total or done == 0)

    def close(self):
        self.progress.close()


class GARun:
    """One GA run as a client of the pool, one generation at a time: `submit(client)` opens the
    batch of the current generation, `finish(workers)` tells the GA its scores and writes the
    generation's files.  A run alone (`run`) or many at once (a study) drive it the same way."""

    def __init__(self, rd: RunDir, writer: "Writer"):
        self.rd, self.spec, self.writer = rd, rd.spec, writer
        self.ga = GA(self.spec.ga, self.spec.maze.load().positions)
        self.state: GAState | None = None
        self.submission: Submission | None = None
        self.t0 = 0.0
        self.agent_steps = 0
        self.generations = 0  # evaluated by this process
        self.last_best: int | None = None  # best total of the last generation evaluated
        self.saved_gen, self.saved_t = 0, time.monotonic()  # the last checkpoint written

    @classmethod
    def create(cls, out: Path, spec: RunSpec, writer: "Writer", runtime: dict | None = None) -> "GARun":
        r = cls(RunDir.create(out, spec, runtime=runtime), writer)
        r.rd.event("started", spec=spec.flat())
        r.state = r.ga.init()
        r.rd.save_checkpoint(r.state.generation, r.state.population)
        r.saved_gen = r.state.generation
        return r

    @classmethod
    def resume(cls, rd: RunDir, writer: "Writer") -> "GARun":
        r = cls(rd, writer)
        gen, population = rd.resume()
        rd.event("resumed", generation=gen)
        r.state = GAState(gen, population)
        r.saved_gen = gen
        return r

    @property
    def done(self) -> bool:
        return self.state.generation > self.spec.ga.generations

    def submit(self, client: PoolClient) -> Submission:
        """Open the batch that scores the current generation.  A generation bred from parents
        goes out as offspring items (parents once per worker as a blob, rows rebuilt there);
        the initial and a resumed generation carry their genomes."""
        state, spec = self.state, self.spec
        g = state.generation
        shared = None if self.ga.per_genome else self.ga.arrangements(g)
        if state.parents is None:
            rows = {"genomes": state.population}
        else:  # the population itself is never needed here, only each item's last row to check it
            rows = {"parents": state.parents, "scale": spec.ga.mutation, "rows": state.rows}
        work = GAWork(spec.ga.population, spec.ga.seed, g, spec.ga.trials, shared, spec.model, spec.maze.text,
                      **rows)

        def elites(results):  # the units the next generation breeds from: confirmed by the coordinator
            return self.ga.tell(state, results["scores"][:, 3])[1][:spec.ga.elites]

        self.t0 = time.monotonic()
        self.submission = client.submit(work, f"ga-{spec.run_name}", critical=elites)
        return self.submission

    def checkpoint(self) -> None:
        """Checkpoint the generation to evaluate next (in the background), unless it is on disk."""
        st = self.state
        if st is not None and st.generation != self.saved_gen:
            # the population is computed (if bred) on the writer's thread, off the workers' path
            self.writer.submit(lambda: self.rd.save_checkpoint(st.generation, st.population))
            self.saved_gen, self.saved_t = st.generation, time.monotonic()

    def finish(self, workers: int) -> dict:
        """The generation's scores are in: select, write its files (in the background), move on."""
        g, state, b = self.state.generation, self.state, self.submission
        scores = b.results["scores"]
        wall = time.monotonic() - self.t0
        nxt, order = self.ga.tell(self.state, scores[:, 3])
        best = order[0]
        rec = {"generation": g, "best_task1": int(scores[best, 0]), "best_task2": int(scores[best, 1]),
               "best_task3": int(scores[best, 2]), "best_total": int(scores[best, 3]),
               "mean_total": float(np.mean(scores[:, 3])), "median_total": float(np.median(scores[:, 3])),
               "agent_steps": int(b.agent_steps)}
        rd, w = self.rd, self.writer
        # files of generation g, in order, in the background: best, history, timing, checkpoint
        w.submit(rd.save_best, g, state.rows([best])[0], scores[best].copy())
        w.submit(rd.append, "history.csv", [g, rec["best_task1"], rec["best_task2"], rec["best_task3"],
                                            rec["best_total"], f"{rec['mean_total']:.4f}",
                                            f"{rec['median_total']:.1f}", rec["agent_steps"]])
        w.submit(rd.append, "timing.csv", [g, f"{wall:.4f}", f"{b.agent_steps / wall:.0f}" if wall > 0 else "0",
                                           workers, b.items, b.requeued, b.simulated])
        self.state = nxt
        if self.done or time.monotonic() - self.saved_t >= CHECKPOINT_S:
            self.checkpoint()
        self.agent_steps += b.agent_steps
        self.generations += 1
        self.last_best = rec["best_total"]
        self.submission = None
        return {**rec, "wall_s": round(wall, 4), "workers": workers}


def run(spec: RunSpec, transport: Transport, out: Path = Path("runs"), resume: Path | None = None,
        quiet: bool = False, jsonl: bool = False, stop_after: int | None = None) -> dict:
    """Run (or resume) the GA; returns the summary.  A new run directory is created only once
    the pool is up, so a start-up that fails leaves nothing behind."""
    writer = Writer()
    r = None
    if resume is not None:
        r = GARun.resume(RunDir.open(resume), writer)
        spec = r.spec
    else:
        RunDir.free(out, spec)  # fail before the pool opens
    early: list = []  # pool events before the run directory exists

    endpoints: list[str] = []

    def event(kind, **kw):
        if kind == "pool":
            endpoints[:] = kw.get("endpoints", [])
        if r is None:
            early.append((kind, kw))
        else:
            r.rd.event(kind, **kw)

    job = f"{spec.run_name}-{uuid.uuid4().hex[:8]}"
    display = Display(quiet, jsonl, spec.ga.generations)
    t_run = time.monotonic()
    eval_wall = 0.0

    def ready() -> Path:  # the session is open: now the run directory may be made
        nonlocal r
        if r is None:
            r = GARun.create(out, spec, writer, runtime={"pool": asdict(transport.pool),
                                                           "namespace": transport.namespace})
            for kind, kw in early:
                r.rd.event(kind, **kw)
        return r.rd.path / "workers.log"

    try:
        with open_pool(transport, job, events=event, log_path=ready) as server:
            rd = r.rd
            display.start(rd.path, endpoints, server.local_workers)
            queue, client = server.queue, pool_client(server)
            gen0 = r.state.generation - 1
            server.describe = lambda: {"kind": "run", "name": spec.ga.name, "seed": spec.ga.seed,
                                       "done": r.state.generation - 1, "total": spec.ga.generations,
                                       "unit": "generation",
                                       "eta_s": eta_s(t_run, gen0, r.state.generation - 1, spec.ga.generations)}
            try:
                while not r.done:
                    client.wait(r.submit(client))
                    rec = r.finish(server.computed())
                    eval_wall += rec["wall_s"]
                    display.generation(rec)
                    if stop_after is not None and r.generations >= stop_after:
                        break
            finally:
                display.close()
                try:
                    r.checkpoint()
                finally:
                    writer.flush()
                    writer.close()
    finally:
        if r is not None:
            r.rd.unlock()
    wall = time.monotonic() - t_run
    summary = {"run_dir": str(rd.path), "generations": r.generations, "last_generation": r.state.generation - 1,
               "agent_steps": int(r.agent_steps), "wall_s": round(wall, 3),
               "agent_steps_per_s": round(r.agent_steps / wall) if wall > 0 else 0,
               "workers": server.computed(), "items": queue.stats.items, "items_requeued": queue.stats.requeued,
               "duplicates": queue.stats.duplicates, "ignored_results": queue.stats.ignored,
               "refused_results": queue.stats.refused, "bad_messages": server.bad_messages,
               "blobs_served": server.blobs_served, **server.trust(),
               "coordinator_cpu_s": round(_cpu_s(), 3),
               "worker_compute_s": round(queue.stats.compute_s, 3), "eval_wall_s": round(eval_wall, 3)}
    rd.event("finished" if r.done else "stopped", **summary)
    return summary


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
