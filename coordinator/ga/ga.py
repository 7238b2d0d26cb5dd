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
    asked for (`GA.rows`, `GA.population`): the workers rebuild them for themselves."""

    generation: int
    given: np.ndarray | None = None  # (N, 360) float64
    parents: np.ndarray | None = None  # (E, 360)
    parent_rows: np.ndarray | None = None  # (E,): where the parents stood in generation - 1
    scale: float = 0.0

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
    """The GA as one ask/tell object: static settings (validated by GASettings) and the maze's
    number of Positions here; what changes is a GAState, made anew each generation.

        state = ga.init()
        while ...:
            ask = ga.ask(state)                   # what to score
            state = ga.tell(state, fitness)       # the next generation
    """

    def __init__(self, settings: GASettings, positions: int):
        s = settings
        self.seed, self.population_size, self.elites = s.seed, s.population, s.elites
        self.mutation, self.init_weight, self.init_eta = s.mutation, s.init_weight, s.init_eta
        self.trials, self.positions = s.trials, int(positions)
        self.per_genome = s.arrangements == "per-genome"

    def init(self) -> GAState:
        pop = random_genomes(rng_for(self.seed, 0, INIT), self.population_size, self.init_weight, self.init_eta)
        return GAState(1, given=pop)

    def ask(self, state: GAState) -> Ask:
        return Ask(state.generation, self.population_size, self.seed, self.trials,
                   None if self.per_genome else self.arrangements(state.generation), state.given, state.parents,
                   state.bred_from, state.scale)

    def rows(self, state: GAState, idx) -> np.ndarray:
        """Rows `idx` of the state's population, without computing the others."""
        if state.given is not None:
            return state.given[np.asarray(idx)]
        return np.stack([offspring(state.parents, self.seed, state.bred_from, state.scale, int(i), 1)[0] for i in idx])

    def population(self, state: GAState) -> np.ndarray:
        """Every row of the state's population."""
        if state.given is not None:
            return state.given
        return offspring(state.parents, self.seed, state.bred_from, state.scale, 0, self.population_size)

    def arrangements(self, generation: int) -> dict:
        """The token arrangements every genome of `generation` is evaluated on ("shared")."""
        return arrangements(self.seed, generation, self.trials, self.positions)

    def arrangements_of(self, generation: int, start: int, count: int) -> dict:
        """The arrangements of rows start..start+count-1 of `generation`: the shared set, or
        each genome's own ((count, trials) arrays) with `arrangements = "per-genome"`."""
        if self.per_genome:
            return genome_arrangements(self.seed, generation, self.trials, self.positions, start, count)
        return self.arrangements(generation)

    def rank(self, state: GAState, fitness: np.ndarray) -> np.ndarray:
        """The state's rows from best to worst by `fitness` (ties in the generation's seeded order)."""
        fitness = np.asarray(fitness)
        if fitness.shape != (self.population_size,) or not np.isfinite(fitness).all():
            raise ValueError(f"fitness must be {self.population_size} finite values")
        return rank(rng_for(self.seed, state.generation, SELECT), fitness)

    def tell(self, state: GAState, fitness: np.ndarray) -> GAState:
        """The next generation, bred from this one's elites by `fitness`."""
        best = self.rank(state, fitness)[: self.elites]
        elites = self.rows(state, best)
        assert elites.shape == (self.elites, GENOME_LEN)
        return GAState(state.generation + 1, parents=elites, parent_rows=best, scale=self.mutation)
