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


@dataclass
class GAState:
    """One generation (1 is the initial one): its population given outright (the initial one,
    a resumed one), or bred from the elites of the generation before, whose rows are computed
    only when asked for (`rows`, `population`): the workers rebuild them for themselves."""

    generation: int
    given: np.ndarray | None = None  # (N, 360) float64
    parents: np.ndarray | None = None  # (E, 360): the elites of generation - 1, best first
    seed: int = 0
    scale: float = 0.0  # the mutation it was bred with
    size: int = 0  # N

    @property
    def population(self) -> np.ndarray:
        if self.given is None:
            self.given = offspring(self.parents, self.seed, self.generation - 1, self.scale, 0, self.size)
        return self.given

    def rows(self, idx) -> np.ndarray:
        """Rows `idx` of the population, without computing the others."""
        if self.given is not None:
            return self.given[np.asarray(idx)]
        return np.stack([offspring(self.parents, self.seed, self.generation - 1, self.scale, int(i), 1)[0]
                         for i in idx])


def rank(rng: np.random.Generator, fitness: np.ndarray) -> np.ndarray:
    """Indices from best to worst; equal fitness in a seeded random order."""
    tiebreak = rng.random(len(fitness))
    return np.lexsort((tiebreak, -np.asarray(fitness)))


class GA:
    """Static settings (validated by GASettings) and the maze's number of Positions."""

    def __init__(self, settings: GASettings, positions: int):
        s = settings
        self.seed, self.population, self.elites = s.seed, s.population, s.elites
        self.mutation, self.init_weight, self.init_eta = s.mutation, s.init_weight, s.init_eta
        self.trials, self.positions = s.trials, int(positions)
        self.per_genome = s.arrangements == "per-genome"

    def init(self) -> GAState:
        pop = random_genomes(rng_for(self.seed, 0, INIT), self.population, self.init_weight, self.init_eta)
        return GAState(1, pop)

    def arrangements(self, generation: int) -> dict:
        """The token arrangements every genome of `generation` is evaluated on ("shared")."""
        return arrangements(self.seed, generation, self.trials, self.positions)

    def arrangements_of(self, generation: int, start: int, count: int) -> dict:
        """The arrangements of rows start..start+count-1 of `generation`: the shared set, or
        each genome's own ((count, trials) arrays) with `arrangements = "per-genome"`."""
        if self.per_genome:
            return genome_arrangements(self.seed, generation, self.trials, self.positions, start, count)
        return self.arrangements(generation)

    def tell(self, state: GAState, fitness: np.ndarray) -> tuple[GAState, np.ndarray]:
        """The next generation from this one's fitness; also returns the ranking (best first)."""
        fitness = np.asarray(fitness)
        if fitness.shape != (self.population,) or not np.isfinite(fitness).all():
            raise ValueError(f"fitness must be {self.population} finite values")
        order = rank(rng_for(self.seed, state.generation, SELECT), fitness)
        elites = state.rows(order[: self.elites])
        assert elites.shape == (self.elites, GENOME_LEN)
        return GAState(state.generation + 1, None, elites, self.seed, self.mutation, self.population), order
