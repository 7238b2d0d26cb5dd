"""The genetic algorithm of docs/MODEL.md section 7 as one ask/tell object (evosax style).

Static settings live in `GA`; what changes lives in `GAState`.  Every random draw comes from a
generator seeded by (seed, generation, purpose): the run is a function of its seed alone,
whoever evaluates the genomes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.evolve import INIT, SELECT, arrangements, genome_arrangements, offspring, rng_for
from common.model.genome import GENOME_LEN, random_genomes

from ..spec import GASettings


@dataclass(frozen=True)
class GAState:
    """One generation (1 is the initial one): its genomes given outright (the initial one, a
    resumed one), or bred from the elites of the generation before (`parents`, best first; the
    rows they held there, `parent_rows`) with mutation `scale`.  Its rows are computed only when
    asked for (`GA.rows`, `GA.population`): the workers rebuild them for themselves.  A value in
    fact: its arrays are read-only."""

    generation: int
    given: np.ndarray | None = None  # (N, 360) float64
    parents: np.ndarray | None = None  # (E, 360)
    parent_rows: np.ndarray | None = None  # (E,): where the parents stood in generation - 1
    scale: float = 0.0

    def __post_init__(self):
        for a in (self.given, self.parents, self.parent_rows):
            if a is not None:
                a.flags.writeable = False

    @property
    def bred_from(self) -> int:
        """The parents' generation, whose mutation draws breed this one."""
        return self.generation - 1


@dataclass(frozen=True)
class Ask:
    """What one generation asks to have scored: every value its work items carry, from one source."""

    generation: int
    n: int
    seed: int
    trials: int
    arrangements: dict | None  # the shared set, or None: each genome draws its own (per-genome)
    given: np.ndarray | None  # the genomes themselves, or
    parents: np.ndarray | None  # the elites they are bred from,
    bred_from: int  # in this generation's draws,
    scale: float  # with this mutation


def rank(rng: np.random.Generator, fitness: np.ndarray) -> np.ndarray:
    """Indices from best to worst; equal fitness in a seeded random order."""
    tiebreak = rng.random(len(fitness))
    return np.lexsort((tiebreak, -np.asarray(fitness)))


class GA:
    """The GA as one ask/tell object: its static settings (`settings`, a GASettings, read where
    they are used) and the maze's number of Positions; what changes is a GAState, made anew
    each generation.

        state = ga.init()
        while ...:
            ask = ga.ask(state)                   # what to score
            state = ga.tell(state, fitness)       # the next generation
    """

    def __init__(self, settings: GASettings, positions: int):
        self.settings, self.positions = settings, int(positions)

    def init(self) -> GAState:
        s = self.settings
        return GAState(1, given=random_genomes(rng_for(s.seed, 0, INIT), s.population, s.init_weight, s.init_eta))

    def ask(self, state: GAState) -> Ask:
        s = self.settings
        shared = None if s.arrangements == "per-genome" else self.arrangements(state.generation)
        return Ask(state.generation, s.population, s.seed, s.trials, shared, state.given, state.parents,
                   state.bred_from, state.scale)

    def rows(self, state: GAState, idx) -> np.ndarray:
        """Rows `idx` of the state's population, without computing the others."""
        if state.given is not None:
            return state.given[np.asarray(idx)]
        seed = self.settings.seed
        return np.stack([offspring(state.parents, seed, state.bred_from, state.scale, int(i), 1)[0] for i in idx])

    def population(self, state: GAState) -> np.ndarray:
        """Every row of the state's population."""
        if state.given is not None:
            return state.given
        return offspring(state.parents, self.settings.seed, state.bred_from, state.scale, 0, self.settings.population)

    def arrangements(self, generation: int) -> dict:
        """The token arrangements every genome of `generation` is evaluated on ("shared")."""
        s = self.settings
        return arrangements(s.seed, generation, s.trials, self.positions)

    def arrangements_of(self, generation: int, start: int, count: int) -> dict:
        """The arrangements of rows start..start+count-1 of `generation`: the shared set, or
        each genome's own ((count, trials) arrays) with `arrangements = "per-genome"`."""
        s = self.settings
        if s.arrangements == "per-genome":
            return genome_arrangements(s.seed, generation, s.trials, self.positions, start, count)
        return self.arrangements(generation)

    def rank(self, state: GAState, fitness: np.ndarray) -> np.ndarray:
        """The state's rows from best to worst by `fitness` (ties in the generation's seeded order)."""
        fitness = np.asarray(fitness)
        n = self.settings.population
        if fitness.shape != (n,) or not np.isfinite(fitness).all():
            raise ValueError(f"fitness must be {n} finite values")
        return rank(rng_for(self.settings.seed, state.generation, SELECT), fitness)

    def elites(self, state: GAState, fitness: np.ndarray) -> np.ndarray:
        """The rows the next generation breeds from, best first: the rule of selection, defined
        here once (the run's pool confirms these units itself: coordinator/ga/run.py)."""
        return self.rank(state, fitness)[: self.settings.elites]

    def tell(self, state: GAState, fitness: np.ndarray) -> GAState:
        """The next generation, bred from this one's elites by `fitness`."""
        best = self.elites(state, fitness)
        parents = self.rows(state, best)
        assert parents.shape == (self.settings.elites, GENOME_LEN)
        return GAState(state.generation + 1, parents=parents, parent_rows=best, scale=self.settings.mutation)
