"""The run directory: settings, history, best genomes, checkpoints, events.

    runs/<name>-<seed>/
        settings.json        effective settings (RunConfig) and the maze text
        history.csv          one row per generation (deterministic columns only)
        timing.csv           per generation: wall seconds, agent-steps/s, workers, requeued
        best/gen_00001.npz   best genome of every generation (spec section 5 arrays + scores)
        checkpoint.npz       population of the next generation, written atomically
        events.jsonl         what happened, with wall-clock times
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from common.genome import GENOME_LEN, save_genome
from common.maze import format_maze, load_maze

CHECKPOINT_FORMAT = 1
HISTORY_COLUMNS = ("generation", "best_task1", "best_task2", "best_task3", "best_total",
                   "mean_total", "median_total", "agent_steps")
TIMING_COLUMNS = ("generation", "wall_s", "agent_steps_per_s", "workers", "items", "requeued")


class RunDirError(ValueError):
    """A run directory or checkpoint that cannot be used, with the reason."""


@dataclass
class RunConfig:
    """Everything that decides a run's results (saved to settings.json)."""

    name: str = "tmaze"  # run name; the directory is <out>/<name>-<seed>
    seed: int = 1  # every random draw derives from it
    generations: int = 1500  # generations to evolve [paper]
    population: int = 1000  # genomes per generation [paper]
    elites: int = 10  # best genomes copied unchanged (reconstruction default)
    mutation: float = 0.01  # offspring gene += U(-mutation, mutation) [paper]
    init_weight: float = 0.3  # initial weights and biases U(-w, w) (reconstruction default)
    init_eta: float = 0.03  # initial learning rates U(-e, e) (reconstruction default)
    trials: int = 10  # trials per task [paper]
    t_max: int = 500  # steps per episode [paper]
    beta: float = 1.0  # sigmoid nonlinearity [paper]
    mu: float = 0.3  # sensory mixing [paper]
    maze: str | None = None  # maze file (None: the default maze of the spec)

    def check(self) -> "RunConfig":
        from common.keys import check_chunk

        check_chunk(self.name, "run name")
        for f in ("generations", "population", "elites", "trials", "t_max"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                raise RunDirError(f"{f} must be a positive integer, got {getattr(self, f)!r}")
        if self.elites > self.population:
            raise RunDirError("elites cannot exceed the population")
        for f in ("mutation", "init_weight", "init_eta", "beta", "mu"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or (f != "beta" and v < 0):
                raise RunDirError(f"{f} must be a finite number, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise RunDirError("seed must be a non-negative integer")
        return self

    def maze_text(self) -> str | None:
        return None if self.maze is None else format_maze(load_maze(self.maze))

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        names = {f.name: f for f in fields(cls)}
        unknown = set(d) - set(names)
        if unknown:
            raise RunDirError(f"unknown settings: {', '.join(sorted(unknown))}")
        vals = {}
        for k, v in d.items():
            default = names[k].default
            if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            vals[k] = v
        return cls(**vals).check()


def config_hash(cfg: RunConfig, maze_text: str | None) -> str:
    blob = json.dumps({"config": dataclasses.asdict(cfg), "maze": maze_text}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def atomic_write(path: Path, write) -> None:
    """Write via `write(fh)` into a temporary file, fsync, then rename over `path`."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class RunDir:
    def __init__(self, path: Path, cfg: RunConfig, maze_text: str | None):
        self.path = Path(path)
        self.cfg = cfg
        self.maze_text = maze_text
        self.hash = config_hash(cfg, maze_text)

    # ------------------------------------------------------------ create / open
    @classmethod
    def create(cls, out: Path, cfg: RunConfig, runtime: dict | None = None) -> "RunDir":
        cfg.check()
        path = Path(out) / f"{cfg.name}-{cfg.seed}"
        if (path / "settings.json").exists():
            raise RunDirError(f"{path} already holds a run; use --resume {path} or another --name/--seed")
        maze_text = cfg.maze_text()
        (path / "best").mkdir(parents=True, exist_ok=True)
        rd = cls(path, cfg, maze_text)
        settings = {"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(cfg), "maze_text": maze_text,
                    "config_hash": rd.hash, "runtime": runtime or {}}
        atomic_write(path / "settings.json", lambda fh: fh.write(json.dumps(settings, indent=2).encode()))
        with open(path / "history.csv", "w", newline="") as fh:
            csv.writer(fh).writerow(HISTORY_COLUMNS)
        with open(path / "timing.csv", "w", newline="") as fh:
            csv.writer(fh).writerow(TIMING_COLUMNS)
        return rd

    @classmethod
    def open(cls, path: Path) -> "RunDir":
        path = Path(path)
        try:
            settings = json.loads((path / "settings.json").read_text())
        except FileNotFoundError:
            raise RunDirError(f"{path} is not a run directory (no settings.json)") from None
        except (OSError, ValueError) as exc:
            raise RunDirError(f"{path}/settings.json is unreadable: {exc}") from None
        if not isinstance(settings, dict) or settings.get("format") != CHECKPOINT_FORMAT:
            raise RunDirError(f"{path}/settings.json has an unknown format")
        cfg = RunConfig.from_dict(settings.get("config", {}))
        rd = cls(path, cfg, settings.get("maze_text"))
        if settings.get("config_hash") != rd.hash:
            raise RunDirError(f"{path}/settings.json does not match its own hash (edited by hand?)")
        return rd

    # ------------------------------------------------------------ checkpoint
    def save_checkpoint(self, generation: int, population: np.ndarray) -> None:
        def write(fh):
            np.savez(fh, format=np.int64(CHECKPOINT_FORMAT), config_hash=np.array(self.hash),
                     generation=np.int64(generation), seed=np.int64(self.cfg.seed),
                     population=np.ascontiguousarray(population, dtype=np.float64))
        atomic_write(self.path / "checkpoint.npz", write)

    def load_checkpoint(self) -> tuple[int, np.ndarray]:
        """(generation to evaluate next, its population); refuses corrupt or foreign files."""
        p = self.path / "checkpoint.npz"
        if not p.exists():
            raise RunDirError(f"{p} does not exist: nothing to resume")
        try:
            with np.load(p, allow_pickle=False) as z:
                fmt = int(z["format"])
                h = str(z["config_hash"])
                gen = int(z["generation"])
                seed = int(z["seed"])
                pop = np.array(z["population"], dtype=np.float64)
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise RunDirError(f"{p} is corrupt or not a checkpoint: {exc}") from None
        if fmt != CHECKPOINT_FORMAT:
            raise RunDirError(f"{p} has checkpoint format {fmt}, expected {CHECKPOINT_FORMAT}")
        if h != self.hash or seed != self.cfg.seed:
            raise RunDirError(f"{p} belongs to another run (settings hash {h}, this run {self.hash})")
        if pop.shape != (self.cfg.population, GENOME_LEN) or not np.isfinite(pop).all():
            raise RunDirError(f"{p} holds a population of shape {pop.shape} or non-finite genes")
        if not 1 <= gen <= self.cfg.generations + 1:
            raise RunDirError(f"{p} names generation {gen}, outside this run")
        return gen, pop

    # ------------------------------------------------------------ per generation
    def save_best(self, generation: int, genome: np.ndarray, scores: np.ndarray) -> None:
        path = self.path / "best" / f"gen_{generation:05d}.npz"
        atomic_write(path, lambda fh: save_genome(fh, genome, generation=generation,
                                                   task1=scores[0], task2=scores[1], task3=scores[2],
                                                   total=scores[3], seed=self.cfg.seed))

    def append(self, name: str, row) -> None:
        with open(self.path / name, "a", newline="") as fh:
            csv.writer(fh).writerow(row)
            fh.flush()

    def truncate_rows(self, name: str, before_generation: int) -> None:
        """Keep the header and rows of generations < before_generation (resume)."""
        p = self.path / name
        with open(p, newline="") as fh:
            rows = list(csv.reader(fh))
        keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) < before_generation]
        atomic_write(p, lambda fh: fh.write("".join(",".join(r) + "\r\n" for r in keep).encode()))

    def event(self, kind: str, **fields_) -> None:
        rec = {"time": round(time.time(), 3), "event": kind, **fields_}
        with open(self.path / "events.jsonl", "a") as fh:
            fh.write(json.dumps(rec, default=str) + "\n")


def read_history(path: Path) -> dict[str, np.ndarray]:
    """history.csv as columns."""
    with open(Path(path), newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) for r in rows]) for c in (rows[0].keys() if rows else HISTORY_COLUMNS)}
