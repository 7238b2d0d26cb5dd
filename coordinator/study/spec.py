"""The study file: a grid of GA runs (cells x seeds) and how to pick each run's two agents.

    name = "paper"                 # output directory: studies/paper/ (or --out DIR)
    seeds = [1, 2, 3]              # or "1-10"
    [settings]                     # any run setting (the flat keys of `coordinator run`), every cell
    generations = 1500
    [agents]
    agent1 = "generation:100"      # also "first-total-at-least:SCORE", "first-partial" and "last"
    agent2 = "last"
    rules = "readings"             # the claims' rule set; choice = "agent1-back": who the choice rule picks among
    [[cell]]
    name = "default"
    [[cell]]
    name = "elites-1"
    elites = 1                     # any run setting
    seeds = [1, 2, 3, 4, 5]        # a cell may name its own seeds

An unknown key, a bad value or a duplicate cell name is a SettingsError (one line) before
anything runs.  A cell's run directories are ordinary ones: `runs/<cell>-<seed>/`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.settings import SettingsError, check, fields, from_mapping, load_toml, setting
from common.wire.keys import check_chunk

from ..spec import MAX_GENERATIONS, RunSpec
from .claims import RULE_SETS

CELL_KEYS = {"name", "seeds"}
CHOICES = ("most-claims", "agent1-back")  # StudyOptions.choice
MAX_SEEDS = 10_000


def parse_seeds(v, where: str) -> tuple[int, ...]:
    """[1, 2, 3] or "1-10" (inclusive)."""
    if isinstance(v, str):
        m = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*", v)
        if not m or int(m.group(1)) > int(m.group(2)):
            raise SettingsError(f"{where}: seeds must be a list of integers or a range like \"1-10\", got {v!r}")
        lo, hi = int(m.group(1)), int(m.group(2))
        if hi - lo >= MAX_SEEDS:
            raise SettingsError(f"{where}: at most {MAX_SEEDS} seeds")
        return tuple(range(lo, hi + 1))
    if not isinstance(v, list) or not v or not all(type(s) is int and s >= 0 for s in v):
        raise SettingsError(f"{where}: seeds must be a non-empty list of non-negative integers or a range like \"1-10\"")
    if len(set(v)) != len(v):
        raise SettingsError(f"{where}: seeds are repeated")
    if len(v) > MAX_SEEDS:
        raise SettingsError(f"{where}: at most {MAX_SEEDS} seeds")
    return tuple(v)


_NUMBERED = re.compile(r"(generation|first-total-at-least):(-?\d+)")


@dataclass(frozen=True)
class AgentRule:
    """Which generation's best genome is an agent: "generation:G", "first-total-at-least:S"
    (the first generation whose best total reaches S; the last if none does), "last", or
    "first-partial" (the first fingerprinted generation whose best genome's strategy class is
    `partial`; generation 100, or the last, if none is)."""

    kind: str
    value: int = 0

    @classmethod
    def parse(cls, text: str, where: str) -> "AgentRule":
        err = cls.error(text)
        if err:
            raise SettingsError(f"{where}: {err}")
        m = _NUMBERED.fullmatch(text)
        return cls(m.group(1), int(m.group(2))) if m else cls(text)

    @staticmethod
    def error(text: str) -> str | None:
        """Why `text` names no rule (None: it names one)."""
        m = _NUMBERED.fullmatch(text)
        if text in ("last", "first-partial") or m and (m.group(1) != "generation" or int(m.group(2)) >= 1):
            return None
        return f"{text!r} is not \"generation:G\", \"first-total-at-least:SCORE\", \"first-partial\" or \"last\""

    @property
    def needs_fingerprints(self) -> bool:
        return self.kind == "first-partial"

    def pick(self, generations: np.ndarray, best_total: np.ndarray, classes: dict[int, str] | None = None) -> int:
        """The generation this rule picks, from a run's history (and, for first-partial, the
        strategy class of every fingerprinted generation)."""
        last = int(generations[-1])
        if self.kind == "last":
            return last
        if self.kind == "generation":
            return min(self.value, last)
        if self.kind == "first-partial":
            if classes is None:
                raise ValueError("first-partial needs the fingerprints")
            hit = [g for g in sorted(classes) if classes[g] == "partial"]
            return hit[0] if hit else min(FALLBACK_GENERATION, last)
        hit = np.flatnonzero(best_total >= self.value)
        return int(generations[hit[0]]) if hit.size else last

    def __str__(self) -> str:
        return self.kind if self.kind in ("last", "first-partial") else f"{self.kind}:{self.value}"


FALLBACK_GENERATION = 100  # first-partial's last resort: the paper's Agent 1
PAPER_AGENT1 = AgentRule("generation", 100)
FIRST_PARTIAL = AgentRule("first-partial")


def second_agent1(rule: AgentRule) -> AgentRule:
    """The Agent-1 rule judged beside a study's own: first-partial beside any other rule, the
    paper's generation 100 beside first-partial."""
    return PAPER_AGENT1 if rule == FIRST_PARTIAL else FIRST_PARTIAL


@dataclass(frozen=True)
class StudyOptions:
    """The study file's top-level settings besides its name, seeds, [settings] and [[cell]]."""

    fingerprint_every: int = setting(10, "fingerprint the best genome of every N-th generation (and of the last)",
                                     lo=1, hi=MAX_GENERATIONS, flag=False)
    rules: str = setting(RULE_SETS[0], "the rules the claims are judged by (coordinator/study/claims.py: RULE_SETS; "
                         "docs/REPLICATION.md)", choices=RULE_SETS, flag=False)
    choice: str = setting(CHOICES[0], "which cells the choice rule picks a full study's cell among: every cell whose "
                          "maze passes its checks (most-claims), or only those that bring the paper's Agent 1 back, "
                          "C3 and C12 reproduced for it (agent1-back; docs/REPLICATION.md)", choices=CHOICES, flag=False)

    def __post_init__(self):
        check(self)


@dataclass(frozen=True)
class AgentSettings:
    """[agents]: which generation's best genome each agent is (AgentRule)."""

    agent1: str = setting(str(PAPER_AGENT1), "Agent 1: generation:G, first-total-at-least:SCORE, first-partial or last",
                          check=AgentRule.error, flag=False)
    agent2: str = setting("last", "Agent 2, in the same forms", check=AgentRule.error, flag=False)

    def __post_init__(self):
        check(self)


TOP_KEYS = {"name", "seeds", "settings", "agents", "cell"} | {f.name for f in fields(StudyOptions)}


@dataclass(frozen=True)
class Cell:
    name: str
    spec: RunSpec  # the cell's settings; ga.name is the cell name, ga.seed set per run
    seeds: tuple[int, ...]

    def run_spec(self, seed: int) -> RunSpec:
        return self.spec.with_flat({"seed": seed})


@dataclass(frozen=True)
class StudySpec:
    name: str
    cells: tuple[Cell, ...]
    agent1: AgentRule
    agent2: AgentRule
    fingerprint_every: int
    rules: str = RULE_SETS[0]
    choice: str = CHOICES[0]

    def runs(self) -> list[tuple[Cell, int]]:
        """Every (cell, seed), seeds first: the first seeds of every cell finish first."""
        n = max(len(c.seeds) for c in self.cells)
        return [(c, c.seeds[k]) for k in range(n) for c in self.cells if k < len(c.seeds)]


def load_study(path: Path) -> StudySpec:
    return parse_study(load_toml(path), str(path))


def _key_chunk(value: str, what: str, where: str) -> None:
    """`value` as one Zenoh key chunk (common.wire.keys.check_chunk), else SettingsError at `where`."""
    try:
        check_chunk(value, what)
    except ValueError as exc:
        raise SettingsError(f"{where}: {exc}") from None


def parse_study(data: dict, where: str = "study") -> StudySpec:
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise SettingsError(f"{where}: unknown keys {', '.join(unknown)} (known: {', '.join(sorted(TOP_KEYS))})")
    name = data.get("name")
    if not isinstance(name, str):
        raise SettingsError(f"{where}: the study needs a name")
    _key_chunk(name, "study name", where)
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise SettingsError(f"{where}: [settings] must be a table")
    for k in ("name", "seed"):
        if k in settings:
            raise SettingsError(f"{where}: [settings] cannot set {k!r} (cells name the runs, seeds number them)")
    try:
        base = RunSpec().with_flat(settings, "key")
    except SettingsError as exc:
        raise SettingsError(f"{where}: [settings]: {exc}") from None
    seeds = parse_seeds(data["seeds"], f"{where}: seeds") if "seeds" in data else None
    try:
        agents = from_mapping(AgentSettings, data.get("agents", {}), "[agents]")
        options = from_mapping(StudyOptions, {f.name: data[f.name] for f in fields(StudyOptions) if f.name in data})
    except SettingsError as exc:
        raise SettingsError(f"{where}: {exc}") from None
    a1, a2 = (AgentRule.parse(r, f"{where}: [agents]") for r in (agents.agent1, agents.agent2))
    raw_cells = data.get("cell", [{"name": "default"}])
    if not isinstance(raw_cells, list) or not raw_cells:
        raise SettingsError(f"{where}: the study needs at least one [[cell]]")
    cells, names = [], set()
    for k, c in enumerate(raw_cells):
        cw = f"{where}: cell {k + 1}"
        if not isinstance(c, dict) or not isinstance(c.get("name"), str):
            raise SettingsError(f"{cw} needs a name")
        cname = c["name"]
        _key_chunk(cname, "cell name", cw)
        if cname in names:
            raise SettingsError(f"{where}: duplicate cell name {cname!r}")
        names.add(cname)
        own = {key: v for key, v in c.items() if key not in CELL_KEYS}
        if "seed" in own:
            raise SettingsError(f"{cw}: a cell names its seeds with seeds = [...]")
        try:
            spec = base.with_flat({**own, "name": cname}, "key", also_known=sorted(CELL_KEYS))
        except SettingsError as exc:
            raise SettingsError(f"{where}: cell {cname!r}: {exc}") from None
        cseeds = parse_seeds(c["seeds"], f"{cw}: seeds") if "seeds" in c else seeds
        if cseeds is None:
            raise SettingsError(f"{cw}: no seeds (give seeds at the top or in the cell)")
        cells.append(Cell(cname, spec, cseeds))
    return StudySpec(name, tuple(cells), a1, a2, options.fingerprint_every, options.rules, options.choice)
