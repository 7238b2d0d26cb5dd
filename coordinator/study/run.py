"""`coordinator study`: a grid of GA runs on one worker pool, each run's behaviour measured.

K runs are in flight at once, each one generation (one batch) at a time; their batches are
open together on one queue, so one run's generation barrier is filled by another's work.  When
a run's last generation is in, its fingerprints (one batch of episodes) are computed on the
same pool and written beside it.  Every run is an ordinary run directory; running the study
again resumes: finished runs are kept, interrupted ones continue from their checkpoints.
"""
from __future__ import annotations

import logging
import time
import uuid
from dataclasses import asdict
from pathlib import Path

import numpy as np

from common.model.genome import load_genome
from common.ops import append_event
from common.wire.jobkey import KEY_FILE

from ..ga.run import GARun, Writer
from ..ga.rundir import RunDir, RunDirError, atomic_write, read_history
from ..inprocess import pool_client
from ..pool.client import PoolClient
from ..pool.session import Transport, open_pool
from ..progress import Progress, eta_s, fmt_duration
from .dynamics import agent_dynamics
from .fingerprint import FINGERPRINTS, FORMAT, BasinBatch, FingerprintBatch, load_fingerprints
from .spec import FALLBACK_GENERATION, Cell, StudySpec, second_agent1

log = logging.getLogger("coordinator.study")

class StudyError(ValueError):
    """A study that cannot go on (a run directory of other settings in the way), with the reason."""


def measured_generations(last: int, every: int) -> list[int]:
    return sorted({g for g in range(every, last + 1, every)} | {last})


class StudyRun:
    """One (cell, seed) of a study: its GA, then its fingerprints (one batch), then the basins
    of its Agent-1 candidates (a second batch: which genomes they are follows from the
    fingerprints), then its agents' traced dynamics (in this process) and the file."""

    def __init__(self, study: StudySpec, cell: Cell, seed: int, runs_dir: Path, writer: Writer):
        self.study, self.cell, self.seed = study, cell, seed
        self.spec = cell.run_spec(seed)
        self.path = runs_dir / self.spec.run_name
        self.writer = writer
        self.ga: GARun | None = None
        self.fp: FingerprintBatch | None = None
        self.basin: BasinBatch | None = None
        self.fp_gens: list[int] = []
        self.agents: tuple[int, int, int] = (0, 0, 0)  # agent 1, agent 1 by the second rule, agent 2
        self.submission = None

    @property
    def name(self) -> str:
        return self.spec.run_name

    def finished(self) -> bool:
        """Fingerprints saved for this very spec: nothing left to do."""
        saved = load_fingerprints(self.path)
        return saved is not None and saved["spec_hash"] == self.spec.hash()

    def complete_dynamics(self) -> None:
        """A finished run fingerprinted before Agent 2's first-sight choices were kept
        (`dyn_first`, rule C11 of the readings rules): compute them for its agents from their
        best genomes (a few traced episodes) and add them to its file; nothing else changes."""
        path = self.path / FINGERPRINTS
        with np.load(path, allow_pickle=False) as z:
            if "dyn_first" in z.files:
                return
            arrays = {k: z[k] for k in z.files}
        rd = RunDir.open(self.path)
        first = [agent_dynamics(load_genome(rd.best_path(int(g))), self.spec)["first"] for g in arrays["dyn_gens"]]
        arrays["dyn_first"] = np.stack(first)
        atomic_write(path, lambda fh: np.savez(fh, **arrays))

    def generations_done(self) -> int:
        if self.ga is not None:
            return self.ga.state.generation - 1
        try:
            return max(0, RunDir.open(self.path).load_checkpoint()[0] - 1)
        except RunDirError:
            return 0

    def start(self, client: PoolClient) -> None:
        """Create or resume the GA run, and open its first batch."""
        if (self.path / "settings.json").exists():
            rd = RunDir.open(self.path)
            if rd.hash != self.spec.hash():
                raise StudyError(f"{self.path} holds a run with other settings than cell {self.cell.name!r} "
                                 f"of this study; move it away or rename the cell")
            self.ga = GARun.resume(rd, self.writer)
        else:
            self.ga = GARun.create(self.path.parent, self.spec, self.writer, runtime={"study": self.study.name})
        self._next(client)

    def _next(self, client: PoolClient) -> None:
        if not self.ga.done:
            self.submission = self.ga.submit(client)
            return
        self.writer.flush()  # the best genomes on disk before they are read
        h = read_history(self.path / "history.csv")
        self.history = h["generation"].astype(int), h["best_total"].astype(int)
        last = int(self.history[0][-1])
        gens = set(measured_generations(last, self.study.fingerprint_every))
        for r in self._rules():  # every agent's generation (first-partial's fallback too) is measured
            gens.add(min(FALLBACK_GENERATION, last) if r.needs_fingerprints else r.pick(*self.history))
        self.fp_gens = sorted(gens)
        self.fp = FingerprintBatch(self._genomes(self.fp_gens), self.spec)
        self.submission = self.fp.submit(client)

    def _rules(self):
        return (self.study.agent1, second_agent1(self.study.agent1), self.study.agent2)

    def _genomes(self, gens) -> np.ndarray:
        return np.stack([load_genome(self.ga.rd.best_path(g)) for g in gens])

    def _basins_next(self, client: PoolClient) -> None:
        """The fingerprints are in: pick the agents, then measure the Agent-1 candidates' basins."""
        self.fps = dict(zip(self.fp_gens, self.fp.fingerprints()))
        classes = {g: f.strategy() for g, f in self.fps.items()}
        self.agents = tuple(r.pick(*self.history, classes) for r in self._rules())
        self.basin_gens = sorted(set(self.agents[:2]))
        self.basin = BasinBatch(self._genomes(self.basin_gens), self.spec)
        self.submission = self.basin.submit(client)

    def advance(self, client: PoolClient, workers: int) -> bool:
        """The open batch is done: go on.  True when the run is finished."""
        client.close(self.submission)
        if self.fp is None:
            self.ga.finish(workers)
            self._next(client)
            return False
        if self.basin is None:
            self._basins_next(client)
            return False
        self._save()
        self.ga.rd.unlock()  # finished: the directory is free for others (a resume, an analysis)
        self.submission = None
        return True

    def _save(self) -> None:
        fps = [self.fps[g] for g in self.fp_gens]
        dyn_gens = sorted(set(self.agents))
        dyn = [agent_dynamics(load_genome(self.ga.rd.best_path(g)), self.spec) for g in dyn_gens]
        arrays = {"format": np.int64(FORMAT), "generations": np.array(self.fp_gens),
                  "default": np.array([f.default for f in fps]),
                  "default_crashes": np.array([f.default_crashes for f in fps]),
                  "single": np.stack([f.single for f in fps]), "single_steps": np.stack([f.single_steps for f in fps]),
                  "task3": np.stack([f.task3 for f in fps]), "noisy": np.stack([f.noisy for f in fps]),
                  "basins": self.basin.basins(), "basin_gens": np.array(self.basin_gens, dtype=np.int64),
                  "basin_pairs": np.array(self.basin.pairs, dtype=np.int64).reshape(-1, 2),
                  "dyn_gens": np.array(dyn_gens, dtype=np.int64), "dyn_motor": np.stack([d["motor"] for d in dyn]),
                  "dyn_after": np.stack([d["after"] for d in dyn]), "dyn_whole": np.stack([d["whole"] for d in dyn]),
                  "dyn_first": np.stack([d["first"] for d in dyn]),
                  "agent1": np.int64(self.agents[0]), "agent1_alt": np.int64(self.agents[1]),
                  "agent2": np.int64(self.agents[2]), "spec_hash": np.array(self.spec.hash())}
        atomic_write(self.path / FINGERPRINTS, lambda fh: np.savez(fh, **arrays))
        self.ga.rd.event("fingerprinted", generations=len(self.fp_gens), agents=list(self.agents))

    def status(self) -> str:
        if self.basin is not None:
            return f"{self.name:<24} basins ({len(self.basin_gens)} genomes x {len(self.basin.pairs)} pairs)"
        if self.fp is not None:
            return f"{self.name:<24} fingerprints ({len(self.fp_gens)} genomes)"
        g = self.ga.state.generation
        total = self.spec.ga.generations
        last = self.ga.last_best if self.ga.last_best is not None else "-"
        return f"{self.name:<24} gen {g:>5}/{total}  best {last}"


class StudyProgress:
    """One line per run in flight plus the study's total and ETA on the one progress display
    (redrawn at most every 0.5 s on a terminal, every 30 s otherwise); nothing with --quiet."""

    def __init__(self, quiet: bool, total_gens: int, done_gens: int, progress: Progress | None = None):
        self.total, self.start_done = total_gens, done_gens
        self.progress = progress or Progress(quiet, tty_s=0.5, plain_s=30.0)
        self.t0 = self.progress.clock()

    def eta(self, done_gens: int) -> float | None:
        return eta_s(self.t0, self.start_done, done_gens, self.total, self.progress.clock())

    def show(self, slots, done_gens: int, runs_done: int, runs: int, final: bool = False) -> None:
        if not self.progress.due(final):
            return
        rate = (done_gens - self.start_done) / max(1e-9, self.progress.clock() - self.t0)
        text = [s.status() for s in slots]
        text.append(f"study: {runs_done}/{runs} runs done, {done_gens}/{self.total} generations, "
                    f"{rate:.2f} gen/s, ETA {fmt_duration(self.eta(done_gens))}")
        self.progress.show(text, final=final)

    def close(self) -> None:
        self.progress.close()


def run_study(study: StudySpec, out: Path, transport: Transport, concurrency: int | None = None,
              quiet: bool = False) -> dict:
    """Run (or resume) every run of the study, then write its tables and page; returns a summary."""
    from .report import write_study  # the page needs matplotlib (about a second): loaded only when written

    out = Path(out)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    writer = Writer()
    todo = [StudyRun(study, c, s, runs_dir, writer) for c, s in study.runs()]
    pending = [r for r in todo if not r.finished()]
    for r in todo:
        if r not in pending:
            r.complete_dynamics()
    workers = transport.pool.local_workers()
    k = concurrency or max(2, 2 + workers // 16)
    total_gens = sum(r.spec.ga.generations for r in todo)
    done_gens = sum(r.spec.ga.generations for r in todo if r not in pending) + \
        sum(r.generations_done() for r in pending)
    progress = StudyProgress(quiet, total_gens, done_gens)
    job = f"study-{study.name}-{uuid.uuid4().hex[:8]}"
    events = out / "events.jsonl"

    def event(kind, **kw):
        append_event(events, kind, **kw)

    t0 = time.monotonic()  # reset once the pool is up: the figure is over evaluation time
    agent_steps = 0
    runs_done = already = len(todo) - len(pending)
    slots: list[StudyRun] = []
    event("study_started", runs=len(todo), pending=len(pending), concurrency=k, pool=asdict(transport.pool))
    if pending:
        def describe():  # (done_gens grows below)
            return {"kind": "study", "name": study.name, "seed": None, "done": done_gens, "total": total_gens,
                    "unit": "generation", "eta_s": progress.eta(done_gens)}

        with open_pool(transport, job, events=event, log_path=out / "workers.log", key_file=out / KEY_FILE,
                       describe=describe) as server:
            client = pool_client(server)
            t0 = time.monotonic()
            try:
                while pending or slots:
                    while pending and len(slots) < k:
                        r = pending.pop(0)
                        r.start(client)
                        slots.append(r)
                    server.wait(lambda: any(s.submission.finished for s in slots),
                                progress=lambda: progress.show(slots, done_gens, runs_done, len(todo)))
                    for s in [s for s in slots if s.submission.finished]:
                        agent_steps += s.submission.agent_steps
                        was_fp = s.fp is not None
                        if s.advance(client, len(server.alive)):
                            slots.remove(s)
                            runs_done += 1
                            event("run_finished", run=s.name)
                        elif not was_fp:
                            done_gens += 1
                    progress.show(slots, done_gens, runs_done, len(todo))
            except BaseException:
                progress.close()  # the shell's next line below the block
                raise
            finally:
                try:
                    for slot in slots:  # a stopped study resumes where its runs were
                        if slot.ga is not None:
                            slot.ga.checkpoint()
                finally:
                    writer.flush()
                    writer.close()
        progress.show([], done_gens, runs_done, len(todo), final=True)
    wall = time.monotonic() - t0
    page = write_study(study, out)
    summary = {"study": str(out), "runs": len(todo), "computed": runs_done - already,
               "agent_steps": int(agent_steps), "wall_s": round(wall, 3),
               "agent_steps_per_s": round(agent_steps / wall) if wall > 0 and agent_steps else 0, "page": str(page)}
    event("study_finished", **summary)
    return summary
