"""`coordinator run`: the GA loop around the ask/tell object, evaluated by the worker pool."""
from __future__ import annotations

import json
import logging
import math
import queue
import resource
import threading
import time
import uuid
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from common.wire.jobkey import KEY_FILE
from common.wire.tmaze import GAWork

from ..behaviour import SingleTokenBatch, single_class
from ..inprocess import pool_client
from ..pool.client import PoolClient, Submission
from ..pool.session import Transport, open_pool
from ..progress import Progress, eta_s, fmt_duration
from ..spec import RunSpec
from . import ledger as ledgers
from .ga import GA, GAState
from .ledger import Unverified
from .rundir import RunDir

log = logging.getLogger("coordinator")

# At most one checkpoint per CHECKPOINT_S seconds, and one whenever a run stops or ends: a
# checkpoint of the whole population every generation (a few ms of writing and fsync beside the
# workers) took about a tenth of a short generation's throughput.  After a crash, a resume
# repeats at most this much work, with the same results.
CHECKPOINT_S = 10.0
MAX_CHECKPOINT_S = 86_400.0  # (--checkpoint-every)


class Writer:
    """Run-directory writes in order on one background thread, so the pool keeps serving the
    next generation while this one's files are written.  `flush()` waits for them."""

    def __init__(self):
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

    def start(self, path: Path, endpoints: list[str], local: int, worker_command: str | None = None) -> None:
        """Where the run writes, where its pool listens, how to watch it and how to add a machine:
        once, first."""
        if self.quiet:
            return
        where = ", ".join(endpoints) or "the configured endpoints"
        self.progress.show([f"run {path}: pool at {where}, {local} local worker{'' if local == 1 else 's'}; "
                            f"`coordinator status {path}` shows it"], final=True)
        if worker_command:
            here = all("127.0.0.1" in e or "localhost" in e for e in endpoints)
            self.progress.show([f"more cores: {worker_command}"
                                + ("  (from other machines: start the run with --listen tcp/0.0.0.0:PORT)" if here else "")],
                               final=True)

    def generation(self, rec: dict, best_class: Callable[[], str] | None = None) -> None:
        """Show generation `rec`'s line if it is due; `best_class()` (the best agent's class, which
        costs a small batch on the pool) is asked only for a line that is shown."""
        if self.jsonl:
            print(json.dumps(rec), flush=True)
        if self.quiet:
            return
        g = rec["generation"]
        now = self.progress.clock()
        if self.first_gen is None:  # the pace counts from the first generation's end: not the workers' start
            self.first_gen, self.t0 = g, now
        done = g - self.first_gen
        force = g % 50 == 0 or g == self.total or done == 0
        if not self.progress.due(force):
            return
        el = now - self.t0
        rate = f"{done / el:.2f} gen/s" if done and el > 0 else "- gen/s"
        eta = eta_s(self.t0, self.first_gen, g, self.total, now)
        what = f" ({best_class()})" if best_class else ""
        line = (f"gen {g}/{self.total}  best {rec['best_total']}{what}  mean {rec['mean_total']:.1f}  "
                f"{rate}  {rec['workers']} workers  ETA {fmt_duration(eta)}")
        self.progress.show([line], force=force)

    def close(self):
        self.progress.close()


class BestClass:
    """The class of a generation's best agent for the progress line (always-left, always-right,
    no-judgment, partial, discriminates; coordinator/behaviour.py): its single-token episodes, one
    small batch (2 P + 1 episodes against a generation's 30,000) asked while the next generation
    is out, so no worker waits for it, and only for a line the display shows.  Display only:
    nothing of it is written."""

    def __init__(self, spec: RunSpec, client: PoolClient):
        self.spec, self.client = spec, client
        self.key: bytes | None = None
        self.label: str | None = None

    def of(self, genome: np.ndarray) -> str:
        key = genome.tobytes()
        if key != self.key:
            b = SingleTokenBatch(genome, self.spec)
            self.client.wait(b.submit(self.client))
            self.key, self.label = key, single_class(b.single())
        return self.label


class GARun:
    """One GA run as a client of the pool, one generation at a time: `submit(client)` opens the
    batch of the current generation, `finish(workers)` tells the GA its scores and writes the
    generation's files.  A run alone (`run`) or many at once (a study) drive it the same way.

    Results of identities the job did not start that nothing confirmed (past their probation,
    coordinator/pool/checks.py) are kept in a ledger by generation.  When the pool finds one of
    those identities out, every result of it in the ledger is computed again here, oldest first,
    and at the first that differs the run goes back to that generation: its rows, best genomes
    and checkpoint are rewound and it is evaluated again (a `rolled_back` event).  A generation
    follows from its parents and the seed, so the ledger keeps the parents (29 kB with 10 elites)
    and the unconfirmed ranges' scores (16 bytes a genome), not populations: at most about 45 kB
    a generation, and nothing for a pool of the job's own workers."""

    def __init__(self, rd: RunDir, writer: "Writer", checkpoint_s: float = CHECKPOINT_S):
        self.rd, self.spec, self.writer = rd, rd.spec, writer
        self.checkpoint_s = checkpoint_s  # at most one checkpoint this often (and one at every stop)
        self.ga = GA(self.spec.ga, self.spec.maze.load().positions)
        self.state: GAState | None = None
        self.submission: Submission | None = None
        self.t0 = 0.0
        self.agent_steps = 0
        self.generations = 0  # evaluated by this process
        self.last_best: int | None = None  # best total of the last generation evaluated
        self.best_genome: np.ndarray | None = None  # and its genome
        self.saved_gen, self.saved_t = 0, time.monotonic()  # the last checkpoint written
        self.client: PoolClient | None = None
        self.ledger: dict[int, Unverified] = {}  # generation -> what it took unconfirmed
        self.audited: set[str] = set()  # liars whose results in the ledger were computed again
        self.rollbacks = 0

    @classmethod
    def create(cls, out: Path, spec: RunSpec, writer: "Writer", runtime: dict | None = None,
               checkpoint_s: float = CHECKPOINT_S) -> "GARun":
        r = cls(RunDir.create(out, spec, runtime=runtime), writer, checkpoint_s)
        r.rd.event("started", spec=spec.flat())
        r.state = r.ga.init()
        r.rd.save_checkpoint(r.state.generation, r.state.given)
        r.saved_gen = r.state.generation
        return r

    @classmethod
    def resume(cls, rd: RunDir, writer: "Writer", checkpoint_s: float = CHECKPOINT_S) -> "GARun":
        r = cls(rd, writer, checkpoint_s)
        # what the generations before the checkpoint took unconfirmed (a liar found out later still counts),
        # read before the resume changes anything
        kept = ledgers.load(rd.path / ledgers.LEDGER_FILE, rd.hash)
        gen, population = rd.resume()
        r.ledger = {g: e for g, e in kept.items() if g < gen}  # (the later ones are evaluated again)
        rd.event("resumed", generation=gen, **({"ledger": sorted(r.ledger)} if r.ledger else {}))
        r.state = GAState(gen, given=population)
        r.saved_gen = gen
        return r

    @property
    def done(self) -> bool:
        return self.state.generation > self.spec.ga.generations

    def work(self, state: GAState) -> GAWork:
        """The work that scores generation `state`.  A bred generation goes out as offspring
        items (parents once per worker as a blob, rows rebuilt there); the initial and a resumed
        generation carry their genomes."""
        spec, ga = self.spec, self.ga
        ask = ga.ask(state)
        # a bred generation's rows are never needed here, only each item's last row to check it
        return GAWork(ask.n, ask.seed, ask.generation, ask.trials, ask.arrangements, spec.model, spec.maze.text,
                      genomes=ask.given, parents=ask.parents, scale=ask.scale, bred_from=ask.bred_from)

    def submit(self, client: PoolClient) -> Submission:
        """Open the batch that scores the current generation."""
        state, ga = self.state, self.ga
        self.t0 = time.monotonic()
        self.client = client
        # the units the next generation breeds from (GA.elites) are confirmed by the coordinator
        self.submission = client.submit(self.work(state), f"ga-{self.spec.run_name}",
                                        critical=lambda results: ga.elites(state, results["scores"][:, 3]))
        return self.submission

    def audit(self) -> bool:
        """Compute again, oldest first, every ledger result of the identities the pool found out
        since the last audit; at the first that differs go back to its generation (True)."""
        liars = (self.client.liars() if self.client is not None else set()) - self.audited
        if not liars:
            return False
        self.audited |= liars
        for g in sorted(self.ledger):
            e = self.ledger[g]
            suspects = ledgers.suspects(e.ranges, liars)  # (by the name claimed too: the ledger may be a resume's)
            work = self.work(e.state) if suspects else None
            for w in suspects:
                for start, count in e.ranges.pop(w):
                    if not self._same(work, e, start, count):
                        self._go_back(g, w, start, count)
                        return True
            if not e.ranges:
                del self.ledger[g]
        return False

    def _same(self, work: GAWork, e: Unverified, start: int, count: int) -> bool:
        """Whether units start.. of generation `e` (its `work`) score here as the ledger says they did."""
        body, _ = self.client.evaluator.compute(work.kind, work.body(start, count), work.blobs.__getitem__)
        return np.array_equal(work.read(body)["scores"], e.scores[start])

    def _go_back(self, g: int, worker: str, start: int, count: int) -> None:
        """Generation `g` took a false result of `worker` (units start..): evaluate it again, and
        forget it and every generation after it."""
        state = self.ledger[g].state
        for k in [k for k in self.ledger if k >= g]:
            del self.ledger[k]
        last = self.state.generation - 1
        self.state = state
        w, rd = self.writer, self.rd
        w.submit(rd.rewind, g)
        kept = self._ledger_copy()
        w.submit(lambda: (ledgers.save(rd.path / ledgers.LEDGER_FILE, kept, rd.hash),
                          rd.save_checkpoint(g, self.ga.population(state))))
        w.flush()  # on disk before anything else: a resume must not continue the false line
        self.saved_gen, self.saved_t = g, time.monotonic()
        self.rollbacks += 1
        log.error("generation %d took a false result of %s (units %d..%d): going back to it from generation %d",
                  g, worker, start, start + count - 1, last)
        rd.event("rolled_back", generation=g, worker=worker, units=[start, start + count - 1], last=last)

    def checkpoint(self) -> None:
        """Checkpoint the generation to evaluate next (in the background), unless it is on disk."""
        st = self.state
        if st is not None and st.generation != self.saved_gen:
            # the population is computed (if bred) on the writer's thread, off the workers' path; the ledger
            # first (one newer than its checkpoint is cut back to it when read)
            kept, rd = self._ledger_copy(), self.rd
            self.writer.submit(lambda: (ledgers.save(rd.path / ledgers.LEDGER_FILE, kept, rd.hash),
                                        rd.save_checkpoint(st.generation, self.ga.population(st))))
            self.saved_gen, self.saved_t = st.generation, time.monotonic()

    def _ledger_copy(self) -> dict:
        """The ledger as it is now, for the writer's thread (audits change it meanwhile)."""
        return {g: Unverified(e.state, {w: list(r) for w, r in e.ranges.items()}, dict(e.scores))
                for g, e in self.ledger.items()}

    def finish(self, workers: int) -> dict | None:
        """The generation's scores are in: select, write its files (in the background), move on.
        None if the run went back instead (an identity was found out: `audit`)."""
        g, state, b = self.state.generation, self.state, self.submission
        scores = b.results["scores"]
        if b.unverified:
            self.ledger[g] = Unverified(state, {w: list(r) for w, r in b.unverified.items()},
                                        {s0: scores[s0:s0 + n].astype(np.int32) for rs in b.unverified.values()
                                         for s0, n in rs})  # (int32: a score is at most a few thousand)
        if self.audit():
            self.submission = None
            return None
        wall = time.monotonic() - self.t0
        nxt = self.ga.tell(state, scores[:, 3])
        best = int(nxt.parent_rows[0])
        rec = {"generation": g, "best_task1": int(scores[best, 0]), "best_task2": int(scores[best, 1]),
               "best_task3": int(scores[best, 2]), "best_total": int(scores[best, 3]),
               "mean_total": float(np.mean(scores[:, 3])), "median_total": float(np.median(scores[:, 3])),
               "agent_steps": int(b.agent_steps)}
        rd, w = self.rd, self.writer
        # files of generation g, in order, in the background: best, history, timing, checkpoint
        w.submit(rd.save_best, g, nxt.parents[0], scores[best].copy())
        w.submit(rd.append, "history.csv", [g, rec["best_task1"], rec["best_task2"], rec["best_task3"],
                                            rec["best_total"], f"{rec['mean_total']:.4f}",
                                            f"{rec['median_total']:.1f}", rec["agent_steps"]])
        w.submit(rd.append, "timing.csv", [g, f"{wall:.4f}", f"{b.agent_steps / wall:.0f}" if wall > 0 else "0",
                                           workers, b.items, b.requeued, b.simulated])
        self.state = nxt
        if self.done or time.monotonic() - self.saved_t >= self.checkpoint_s:
            self.checkpoint()
        self.agent_steps += b.agent_steps
        self.generations += 1
        self.last_best, self.best_genome = rec["best_total"], nxt.parents[0]
        self.submission = None
        return {**rec, "wall_s": round(wall, 4), "workers": workers}


class _RunJob:
    """A run's side of its pool: the GA run, made once the pool is up (so that a start-up that
    fails leaves nothing behind), its events (the pool's first ones kept until the run directory
    exists), the endpoints its workers were told, and what it says to `coordinator status`."""

    def __init__(self, spec: RunSpec, transport: Transport, out: Path, writer: "Writer", run: GARun | None,
                 checkpoint_s: float = CHECKPOINT_S):
        self.spec, self.transport, self.out, self.writer, self.run = spec, transport, out, writer, run
        self.checkpoint_s = checkpoint_s
        self.early: list = []
        self.endpoints: list[str] = []
        self.worker_command: str | None = None  # how a machine of the user's joins, with the run's key
        self.t0 = time.monotonic()
        self.gen0 = 0

    def event(self, kind: str, **kw) -> None:
        if kind == "pool":
            self.endpoints = list(kw.get("endpoints", []))
            self.worker_command = kw.get("worker_command")
        if self.run is None:
            self.early.append((kind, kw))
        else:
            self.run.rd.event(kind, **kw)

    def ready(self) -> Path:
        """The session is open: the run directory may be made now; its workers' log."""
        if self.run is None:
            self.run = GARun.create(self.out, self.spec, self.writer,
                                    runtime={"pool": asdict(self.transport.pool), "namespace": self.transport.namespace},
                                    checkpoint_s=self.checkpoint_s)
            for kind, kw in self.early:
                self.run.rd.event(kind, **kw)
        self.gen0 = self.run.state.generation - 1
        return self.run.rd.path / "workers.log"

    def describe(self) -> dict:
        total = self.spec.ga.generations
        done = 0 if self.run is None else self.run.state.generation - 1  # asked before the directory exists
        return {"kind": "run", "name": self.spec.ga.name, "seed": self.spec.ga.seed, "done": done, "total": total,
                "unit": "generation", "eta_s": eta_s(self.t0, self.gen0, done, total)}


def run(spec: RunSpec, transport: Transport, out: Path = Path("runs"), resume: Path | None = None,
        quiet: bool = False, jsonl: bool = False, stop_after: int | None = None,
        checkpoint_s: float = CHECKPOINT_S) -> dict:
    """Run (or resume) the GA; returns the summary."""
    writer = Writer()
    if resume is not None:
        r = GARun.resume(RunDir.open(resume), writer, checkpoint_s)
        spec = r.spec
    else:
        RunDir.free(out, spec)  # fail before the pool opens
        r = None
    job = _RunJob(spec, transport, out, writer, r, checkpoint_s)
    display = Display(quiet, jsonl, spec.ga.generations)
    eval_wall = 0.0
    try:
        with open_pool(transport, f"{spec.run_name}-{uuid.uuid4().hex[:8]}", events=job.event, log_path=job.ready,
                       describe=job.describe, key_file=lambda: job.run.rd.path / KEY_FILE) as server:
            r = job.run
            display.start(r.rd.path, job.endpoints, server.local_workers, job.worker_command)
            client = pool_client(server)
            best = None if quiet else BestClass(spec, client)

            def more() -> bool:
                return not r.done and (stop_after is None or r.generations < stop_after)

            try:
                sub = r.submit(client) if more() else None
                while sub is not None:
                    client.wait(sub)
                    rec = r.finish(server.computed())
                    sub = r.submit(client) if more() else None  # the next generation goes out first
                    if rec is not None:  # (None: the run went back to an earlier generation)
                        eval_wall += rec["wall_s"]
                        genome = r.best_genome
                        display.generation(rec, best and (lambda: best.of(genome)))
            finally:
                display.close()
                try:
                    r.checkpoint()
                finally:
                    writer.flush()
                    writer.close()
    finally:
        if job.run is not None:
            job.run.rd.unlock()
    summary = _summary(r, server, time.monotonic() - job.t0, eval_wall)
    r.rd.event("finished" if r.done else "stopped", **summary)
    return summary


def _summary(r: GARun, server, wall: float, eval_wall: float) -> dict:
    """A run's last line: where, how far, what it cost, what the pool saw."""
    stats = server.queue.stats
    return {"run_dir": str(r.rd.path), "generations": r.generations, "last_generation": r.state.generation - 1,
            "agent_steps": int(r.agent_steps), "wall_s": round(wall, 3),
            "agent_steps_per_s": round(r.agent_steps / wall) if wall > 0 else 0,
            "workers": server.computed(), "items": stats.items, "items_requeued": stats.requeued,
            "duplicates": stats.duplicates, "ignored_results": stats.ignored,
            "refused_results": stats.refused, "bad_messages": server.bad_messages,
            "blobs_served": server.blobs_served, **server.trust(), "rollbacks": r.rollbacks,
            "coordinator_cpu_s": round(_cpu_s(), 3),
            "worker_compute_s": round(stats.compute_s, 3), "eval_wall_s": round(eval_wall, 3)}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
