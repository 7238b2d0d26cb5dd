"""The run spec: every setting that decides a run's results, in one frozen tree.

    RunSpec
      ga     GASettings   name, seed, generations, population, elites, mutation, initial ranges, trials
      model  ModelParams  beta, mu, t_max and the points of the score (common/model/params.py)
      maze   MazeSource   the maze named or file given and its text (both None: the built-in maze)

Defaults, help and bounds are written once, on the fields; the command-line flags, the TOML
file (flat keys: `seed = 3`, `t_max = 300`, `maze = "my.maze"` or a shipped maze's name), settings.json, `--resume`, the
workers' parameters and the analysis all come from this tree.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from common.evolve import ARRANGEMENTS, MAX_MUTATION
from common.model.maze import (BUILTIN_MAZE, DEFAULT_MAZE, Maze, MazeError, builtin_maze, format_maze, load_maze,
                               parse_maze, shipped_maze, shipped_names)
from common.model.constants import CRASH_COUNTS, GATES
from common.model.params import MAX_TRIALS, ModelParams
from common.settings import SettingsError, add_flags, check, coerce, fields, from_mapping, given, setting, to_mapping
from common.wire.keys import check_chunk

MAX_GENERATIONS = 1_000_000
MAX_POPULATION = 1_000_000


def _name_ok(v: str) -> str | None:
    if len(v) > 100:
        return "at most 100 characters"
    try:
        check_chunk(v, "run name")
    except ValueError as exc:
        return str(exc)
    return None


@dataclass(frozen=True)
class GASettings:
    """The genetic algorithm of docs/MODEL.md section 7."""

    name: str = setting("tmaze", "run name; the run directory is <out>/<name>-<seed>", check=_name_ok)
    seed: int = setting(1, "run seed: every random draw derives from it", lo=0, hi=2**63 - 1)
    generations: int = setting(1500, "generations to evolve [paper]", lo=1, hi=MAX_GENERATIONS)
    population: int = setting(1000, "genomes per generation [paper]", lo=1, hi=MAX_POPULATION)
    elites: int = setting(10, "best genomes copied unchanged into the next generation", lo=1, hi=MAX_POPULATION)
    mutation: float = setting(0.01, "offspring genes += U(-mutation, mutation) [paper]", lo=0.0, hi=MAX_MUTATION)
    init_weight: float = setting(0.3, "initial weights and biases U(-w, w)", lo=0.0, hi=100.0)
    init_eta: float = setting(0.03, "initial learning rates U(-e, e)", lo=0.0, hi=100.0)
    trials: int = setting(10, "trials per task and generation [paper]", lo=1, hi=MAX_TRIALS)
    arrangements: str = setting("shared", "token arrangements: one set per generation for every genome (shared) "
                                "or each genome its own, drawn from (seed, generation, genome index) (per-genome)",
                                choices=ARRANGEMENTS)

    def __post_init__(self):
        check(self)
        if self.elites > self.population:
            raise SettingsError(f"elites ({self.elites}) cannot exceed the population ({self.population})")


@dataclass(frozen=True)
class MazeSource:
    """The maze of a run: where it came from (for the record) and its text (what counts).

    file: a shipped maze's name (`stem3-climb60-bar`) or the file given; text: the maze in the
    canonical format of `format_maze`.  Both None is the built-in maze (BUILTIN_MAZE), as every
    run recorded it before the default changed (issue 17): such run directories keep their maze.
    """

    file: str | None = None
    text: str | None = None

    @classmethod
    def read(cls, value: str) -> "MazeSource":
        """The maze named `value` (a shipped maze, docs/MODEL.md section 10) or in file `value`.

        A name wins over a file of the same name in the working directory; write ./NAME for the file.
        """
        if not isinstance(value, str) or not value:
            raise SettingsError(f"maze must be a shipped maze's name or a file name, got {value!r}")
        if value == BUILTIN_MAZE:
            return cls()
        if value in shipped_names():
            return _shipped(value)
        if "/" not in value and not Path(value).exists():
            raise MazeError(f"no shipped maze or file called {value!r} (shipped: {', '.join(shipped_names())})")
        maze = load_maze(value)  # MazeError (a SettingsError's sibling) with the reason
        return cls(value, format_maze(maze))

    @classmethod
    def default(cls) -> "MazeSource":
        """A new run's maze (DEFAULT_MAZE)."""
        return cls.read(DEFAULT_MAZE)

    def load(self) -> Maze:
        if self.text is None:
            return builtin_maze()
        name = Path(self.file).name if self.file else "maze"
        return parse_maze(self.text, name)

    @property
    def name(self) -> str:
        return BUILTIN_MAZE if self.text is None else Path(self.file or "maze").name


@lru_cache(maxsize=None)
def _shipped(name: str) -> MazeSource:
    """A shipped maze as a run records it (read once: every RunSpec() starts from the default)."""
    return MazeSource(name, format_maze(shipped_maze(name)))


# where each flat key lives
_GROUPS = {"ga": GASettings, "model": ModelParams}
# settings added after runs were recorded, with the value every run had before: a record leaves
# them out at that value, so the spec hash of every run made before them holds
_LATER = {"ga": {"arrangements": "shared"}, "model": {"gate": GATES[0], "crashes": CRASH_COUNTS[0]}}


def _owner(key: str) -> str | None:
    for group, cls in _GROUPS.items():
        if key in {f.name for f in fields(cls)}:
            return group
    return "maze" if key == "maze" else None


def flat_keys() -> list[str]:
    return [f.name for cls in _GROUPS.values() for f in fields(cls)] + ["maze"]


@dataclass(frozen=True)
class RunSpec:
    ga: GASettings = field(default_factory=GASettings)
    model: ModelParams = field(default_factory=ModelParams)
    maze: MazeSource = field(default_factory=MazeSource.default)

    # ------------------------------------------------------------------ building
    def with_flat(self, values: dict, where: str = "settings", also_known=()) -> "RunSpec":
        """This spec with flat keys changed (`seed`, `t_max`, `maze` = a file, ...); an unknown
        key's error lists the known ones, with `also_known` (keys the caller takes itself)."""
        unknown = sorted(k for k in values if _owner(k) is None)
        if unknown:
            raise SettingsError(f"unknown {where}: {', '.join(map(str, unknown))} "
                                f"(known: {', '.join([*flat_keys(), *also_known])})")
        parts = {g: to_mapping(getattr(self, g)) for g in _GROUPS}
        maze = self.maze
        for k, v in values.items():
            g = _owner(k)
            if g == "maze":
                try:
                    maze = MazeSource.read(v)
                except MazeError as exc:
                    raise SettingsError(str(exc)) from None
            else:
                parts[g][k] = coerce(_GROUPS[g], k, v)
        return RunSpec(**{g: from_mapping(cls, parts[g], where) for g, cls in _GROUPS.items()}, maze=maze)

    def flat(self) -> dict:
        out = {}
        for g in _GROUPS:
            out.update(to_mapping(getattr(self, g)))
        out["maze"] = self.maze.file if self.maze.text is not None else BUILTIN_MAZE  # with_flat reads it back
        return out

    # ------------------------------------------------------------------ files
    def to_json(self) -> dict:
        parts = {g: to_mapping(getattr(self, g)) for g in _GROUPS}
        for g, later in _LATER.items():  # at the value every run had before they existed: old hashes hold
            for k, before in later.items():
                if parts[g][k] == before:
                    del parts[g][k]
        return {**parts, "maze": {"file": self.maze.file, "text": self.maze.text}}

    @classmethod
    def from_json(cls, obj) -> "RunSpec":
        if not isinstance(obj, dict) or set(obj) != {"ga", "model", "maze"}:
            raise SettingsError("a run spec has exactly the parts ga, model and maze")
        m = obj["maze"]
        if not isinstance(m, dict) or set(m) != {"file", "text"} or \
                not all(v is None or isinstance(v, str) for v in m.values()):
            raise SettingsError("the maze part holds a file name and a text")
        maze = MazeSource(m["file"], m["text"])
        if maze.text is not None:
            try:
                maze.load()
            except MazeError as exc:
                raise SettingsError(f"the run's maze: {exc}") from None
        return cls(from_mapping(GASettings, obj["ga"], "GA settings"),
                   from_mapping(ModelParams, obj["model"], "model parameters"), maze)

    def hash(self) -> str:
        blob = json.dumps(self.to_json(), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def run_name(self) -> str:
        return f"{self.ga.name}-{self.ga.seed}"


# ---------------------------------------------------------------------- the command line

def add_spec_flags(parser, groups=("ga", "model", "maze")) -> None:
    """Flags for the spec's fields (default None: the caller sees what was given)."""
    titles = {"ga": "GA settings", "model": "model parameters"}
    for g in groups:
        if g == "maze":
            parser.add_argument("--maze", default=None, metavar="NAME|FILE",
                                help=f"a shipped maze ({', '.join(shipped_names())}) or a maze file "
                                     f"(docs/MODEL.md section 10; default: {DEFAULT_MAZE})")
        else:
            add_flags(parser, _GROUPS[g], titles[g])


def given_flat(args, groups=("ga", "model", "maze")) -> dict:
    """The spec's flat keys set on the command line."""
    out = {}
    for g in groups:
        if g == "maze":
            if getattr(args, "maze", None) is not None:
                out["maze"] = args.maze
        else:
            out.update(given(_GROUPS[g], args))
    return out
