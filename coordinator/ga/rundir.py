"""The run directory: settings, history, best genomes, checkpoints, events.

    runs/<name>-<seed>/
        settings.json        the run spec (coordinator/spec.py) with the maze text, and its hash
        history.csv          one row per generation (deterministic columns only)
        timing.csv           per generation: wall seconds, agent-steps/s, workers, requeued
        best/gen_00001.npz   best genome of every generation (docs/MODEL.md section 5 arrays + scores)
        checkpoint.npz       population of the next generation, written atomically
        ledger.npz           what closed generations took unconfirmed (coordinator/ga/ledger.py), written before it
        worker.key           the run's worker key (common/wire/jobkey.py), made at its start
        events.jsonl         what happened, with wall-clock times
"""
from __future__ import annotations

import csv
import fcntl
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

from common.model.genome import GENOME_LEN, save_genome
from common.ops import append_event
from common.settings import SettingsError

from ..spec import MazeSource, RunSpec
from .ga import GA

FORMAT = 2  # of settings.json and checkpoint.npz; format 1 (before the run spec) is read, not resumed
HISTORY_COLUMNS = ("generation", "best_task1", "best_task2", "best_task3", "best_total",
                   "mean_total", "median_total", "agent_steps")
TIMING_COLUMNS = ("generation", "wall_s", "agent_steps_per_s", "workers", "items", "requeued", "simulated_steps")


class RunDirError(ValueError):
    """A run directory or checkpoint that cannot be used, with the reason."""


def _legacy_spec(settings: dict) -> RunSpec:
    """The spec of a run directory of format 1 (flat `config`, `maze_text` beside it)."""
    cfg = dict(settings.get("config") or {})
    maze_file = cfg.pop("maze", None)
    spec = RunSpec().with_flat(cfg, "settings of a format-1 run")
    return RunSpec(spec.ga, spec.model, MazeSource(maze_file, settings.get("maze_text")))


def atomic_write(path: Path, write) -> None:
    """Write via `write(fh)` into a temporary file, fsync, then rename over `path`."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _row_text(row) -> bytes:
    return (",".join(map(str, row)) + "\n").encode()


class RunDir:
    """A run directory.  A coordinator that writes it holds its lock (`lock()`) for as long as
    it runs; the checkpoint records the run's spec hash and the digest of history.csv up to it,
    so that a resume refuses a directory whose files belong to different runs."""

    def __init__(self, path: Path, spec: RunSpec, resumable: bool = True):
        self.path = Path(path)
        self.spec = spec
        self.hash = spec.hash()
        self.resumable = resumable
        self._lock = None
        self._history = hashlib.sha256()  # digest of the history rows written so far

    # ------------------------------------------------------------ the lock
    def lock(self) -> "RunDir":
        """Take the directory's exclusive lock, or raise RunDirError naming who holds it."""
        fh = open(self.path / ".lock", "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise RunDirError(f"{self.path} is in use by {holder}; one coordinator per run directory") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"coordinator pid {os.getpid()}")
        fh.flush()
        self._lock = fh
        return self

    def unlock(self) -> None:
        if self._lock is not None:
            (self.path / ".lock").unlink(missing_ok=True)  # while held: a finished run leaves no lock file
            self._lock.close()  # closing the file releases the lock
            self._lock = None

    @staticmethod
    def in_use(path: Path) -> bool:
        """Whether a coordinator holds the lock of run (or study) directory `path` now."""
        try:
            fh = open(Path(path) / ".lock", "r")
        except OSError:
            return False
        with fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                return True
            fcntl.flock(fh, fcntl.LOCK_UN)
            return False

    # ------------------------------------------------------------ create / open
    @staticmethod
    def unstarted(path: Path) -> bool:
        """Whether `path` holds a run that has nothing to lose: settings.json but no checkpoint,
        no generation in history.csv and no best genome (a coordinator stopped between making
        the directory and its first checkpoint).  Such a directory is resumed from generation 1
        or taken over by a fresh start."""
        path = Path(path)
        if not (path / "settings.json").exists() or (path / "checkpoint.npz").exists():
            return False
        if any((path / "best").glob("gen_*.npz")):
            return False
        try:
            with open(path / "history.csv", newline="", encoding="utf-8") as fh:
                rows = [r for r in csv.reader(fh) if r]
        except FileNotFoundError:
            return True
        except (OSError, ValueError, csv.Error):
            return False
        return len(rows) <= 1 and (not rows or tuple(rows[0]) == HISTORY_COLUMNS)

    @classmethod
    def free(cls, out: Path, spec: RunSpec) -> Path:
        """The directory a new run of `spec` gets under `out`, or RunDirError if it holds a run
        (one that never got to its first checkpoint does not count: `unstarted`)."""
        path = Path(out) / spec.run_name
        if (path / "settings.json").exists() and not cls.unstarted(path):
            raise RunDirError(f"{path} already holds a run; use --resume {path} or another --name/--seed")
        return path

    @classmethod
    def create(cls, out: Path, spec: RunSpec, runtime: dict | None = None) -> "RunDir":
        path = cls.free(out, spec)
        (path / "best").mkdir(parents=True, exist_ok=True)
        rd = cls(path, spec).lock()
        try:
            cls.free(out, spec)  # another coordinator may have got here first
        except RunDirError:
            rd.unlock()
            raise
        previous = None
        if (path / "settings.json").exists():  # unstarted: taken over; other settings are kept beside
            old = (path / "settings.json").read_bytes()
            try:
                same = json.loads(old).get("spec_hash") == rd.hash
            except (ValueError, AttributeError):
                same = False
            previous = "the same settings" if same else f"settings.unstarted-{int(time.time())}.json"
            if not same:
                atomic_write(path / previous, lambda fh: fh.write(old))
        settings = {"format": FORMAT, "spec": spec.to_json(), "spec_hash": rd.hash, "runtime": runtime or {}}
        atomic_write(path / "settings.json", lambda fh: fh.write(json.dumps(settings, indent=2).encode()))
        rd._headers()
        if previous is not None:
            rd.event("taken_over", reason="the run in this directory stopped before its first checkpoint",
                     previous_settings=previous)
        return rd

    def _headers(self) -> None:
        """history.csv and timing.csv with their headers only."""
        with open(self.path / "history.csv", "w", newline="") as fh:
            csv.writer(fh).writerow(HISTORY_COLUMNS)
        with open(self.path / "timing.csv", "w", newline="") as fh:
            csv.writer(fh).writerow(TIMING_COLUMNS)

    @classmethod
    def open(cls, path: Path) -> "RunDir":
        """A run directory as it is on disk: its spec, checked against its hash."""
        path = Path(path)
        if not path.is_dir():
            raise RunDirError(f"{path} is not a run directory")
        try:
            settings = json.loads((path / "settings.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise RunDirError(f"{path} is not a run directory (no settings.json)") from None
        except (OSError, ValueError) as exc:
            raise RunDirError(f"{path}/settings.json is unreadable: {exc}") from None
        fmt = settings.get("format") if isinstance(settings, dict) else None
        try:
            if fmt == FORMAT:
                rd = cls(path, RunSpec.from_json(settings.get("spec")))
                if settings.get("spec_hash") != rd.hash:
                    raise RunDirError(f"{path}/settings.json does not match its own hash (edited by hand?)")
                return rd
            if fmt == 1:
                return cls(path, _legacy_spec(settings), resumable=False)
        except SettingsError as exc:
            raise RunDirError(f"{path}/settings.json: {exc}") from None
        raise RunDirError(f"{path}/settings.json has an unknown format {fmt!r}")

    # ------------------------------------------------------------ checkpoint
    def save_checkpoint(self, generation: int, population: np.ndarray) -> None:
        history = self._history.hexdigest()  # of the rows of generations < generation

        def write(fh):
            np.savez(fh, format=np.int64(FORMAT), spec_hash=np.array(self.hash),
                     generation=np.int64(generation), seed=np.int64(self.spec.ga.seed),
                     history_sha=np.array(history), population=np.ascontiguousarray(population, dtype=np.float64))
        atomic_write(self.path / "checkpoint.npz", write)

    def load_checkpoint(self) -> tuple[int, np.ndarray]:
        """(generation to evaluate next, its population); refuses corrupt or foreign files."""
        p = self.path / "checkpoint.npz"
        if not self.resumable:
            raise RunDirError(f"{self.path} was written by an older version: it can be analysed, not resumed")
        if not p.exists():
            raise RunDirError(f"{p} does not exist: nothing to resume")
        try:
            with np.load(p, allow_pickle=False) as z:
                fmt = int(z["format"])
                h = str(z["spec_hash"])
                gen = int(z["generation"])
                seed = int(z["seed"])
                self._checkpoint_history = str(z["history_sha"])
                pop = np.array(z["population"], dtype=np.float64)
        except Exception as exc:  # a torn or foreign file: zipfile, numpy and pickle errors alike
            raise RunDirError(f"{p} is corrupt or not a checkpoint: {type(exc).__name__}: {exc}") from None
        if fmt != FORMAT:
            raise RunDirError(f"{p} has checkpoint format {fmt}, expected {FORMAT}")
        if h != self.hash or seed != self.spec.ga.seed:
            raise RunDirError(f"{p} belongs to another run (spec hash {h}, this run {self.hash})")
        if pop.shape != (self.spec.ga.population, GENOME_LEN) or not np.isfinite(pop).all():
            raise RunDirError(f"{p} holds a population of shape {pop.shape} or non-finite genes")
        if not 1 <= gen <= self.spec.ga.generations + 1:
            raise RunDirError(f"{p} names generation {gen}, outside this run")
        return gen, pop

    def resume(self) -> tuple[int, np.ndarray]:
        """Lock the directory, load the checkpoint, check that history.csv is the one the
        checkpoint was written after, and only then cut history.csv and timing.csv back to it."""
        self.lock()
        try:
            if self.resumable and self.unstarted(self.path):  # stopped before its first checkpoint

                self._history = hashlib.sha256()
                self._headers()
                return 1, GA(self.spec.ga, self.spec.maze.load().positions).init().given
            gen, pop = self.load_checkpoint()
            rows, digest = self._history_before(gen)
            if len(rows) != gen - 1 or digest.hexdigest() != self._checkpoint_history:
                raise RunDirError(f"{self.path}: history.csv does not belong to checkpoint.npz (a mix of runs?); "
                                  "refusing to resume, nothing was changed")
            self._history = digest
            self.truncate_rows("history.csv", gen)
            self.truncate_rows("timing.csv", gen, TIMING_COLUMNS)
        except BaseException:
            self.unlock()
            raise
        return gen, pop

    # ------------------------------------------------------------ per generation
    def best_path(self, generation: int) -> Path:
        return self.path / "best" / f"gen_{generation:05d}.npz"

    def best_generations(self) -> list[int]:
        """Generations whose best genome is saved, in order."""
        gens = []
        for f in (self.path / "best").glob("gen_*.npz"):
            try:
                gens.append(int(f.stem.split("_")[1]))
            except (IndexError, ValueError):
                continue
        return sorted(gens)

    def save_best(self, generation: int, genome: np.ndarray, scores: np.ndarray) -> None:
        path = self.best_path(generation)
        atomic_write(path, lambda fh: save_genome(fh, genome, generation=generation,
                                                   task1=scores[0], task2=scores[1], task3=scores[2],
                                                   total=scores[3], seed=self.spec.ga.seed))

    def append(self, name: str, row) -> None:
        with open(self.path / name, "a", newline="") as fh:
            csv.writer(fh).writerow(row)
            fh.flush()
        if name == "history.csv":
            self._history.update(_row_text(row))

    def _rows(self, name: str) -> list[list[str]]:
        p = self.path / name
        try:
            with open(p, newline="", encoding="utf-8") as fh:
                rows = list(csv.reader(fh))
            for r in rows[1:]:
                if r:
                    int(r[0])
            return rows if rows else [[]]
        except (OSError, ValueError, csv.Error) as exc:
            raise RunDirError(f"{p} is unreadable ({type(exc).__name__}: {exc})") from None

    def _history_before(self, generation: int):
        """history.csv's rows of generations < `generation`, and their digest (the checkpoint's)."""
        rows = [r for r in self._rows("history.csv")[1:] if r and int(r[0]) < generation]
        digest = hashlib.sha256()
        for r in rows:
            digest.update(_row_text(r))
        return rows, digest

    def truncate_rows(self, name: str, before_generation: int, header=None) -> None:
        """Keep the header (or write `header`: a column added since the run began leaves its
        earlier rows short) and rows of generations < before_generation (resume)."""
        p = self.path / name
        rows = self._rows(name)
        keep = [list(header or rows[0])] + [r for r in rows[1:] if r and int(r[0]) < before_generation]
        atomic_write(p, lambda fh: fh.write("".join(",".join(r) + "\r\n" for r in keep).encode()))

    def rewind(self, generation: int) -> None:
        """Forget generations >= `generation` (a run going back to it): their rows of history.csv
        and timing.csv and their best genomes."""
        _, digest = self._history_before(generation)
        self.truncate_rows("history.csv", generation)
        self.truncate_rows("timing.csv", generation, TIMING_COLUMNS)
        self._history = digest
        for g in self.best_generations():
            if g >= generation:
                self.best_path(g).unlink(missing_ok=True)

    def event(self, kind: str, **fields_) -> None:
        append_event(self.path / "events.jsonl", kind, **fields_)


def read_history(path: Path) -> dict[str, np.ndarray]:
    """history.csv as columns."""
    with open(Path(path), newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) for r in rows]) for c in (rows[0].keys() if rows else HISTORY_COLUMNS)}
