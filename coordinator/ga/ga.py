"""The genetic algorithm of docs/MODEL.md section 7 as one ask/tell object (evosax style).

Static settings live in `GA`; what changes lives in `GAState`.  Every random draw comes from a
generator seeded by (seed, generation, purpose): the run is a function of its seed alone,
whoever evaluates the genomes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.evolve import ARRANGE, INIT, SELECT, offspring, rng_for
from common.model.genome import GENOME_LEN, random_genomes

from ..spec import GASettings


@dataclass
class GAState:
    generation: int  # the generation `population` belongs to (1 is the initial one)
    population: np.ndarray  # (N, 360) float64
    parents: np.ndarray | None = None  # the elites of generation - 1 it was bred from (common.evolve.offspring)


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

    def init(self) -> GAState:
        pop = random_genomes(rng_for(self.seed, 0, INIT), self.population, self.init_weight, self.init_eta)
        return GAState(1, pop)

    def arrangements(self, generation: int) -> dict:
        """The token arrangements every genome of `generation` is evaluated on."""
        rng = rng_for(self.seed, generation, ARRANGE)
        k, p = self.trials, self.positions
        return {"task1": rng.integers(1, p + 1, k), "task2": rng.integers(1, p + 1, k),
                "task3": rng.integers(1, p + 1, (k, 2))}

    def ask(self, state: GAState) -> tuple[np.ndarray, dict]:
        return state.population, self.arrangements(state.generation)

    def tell(self, state: GAState, fitness: np.ndarray) -> tuple[GAState, np.ndarray]:
        """The next generation from this one's fitness; also returns the ranking (best first)."""
        fitness = np.asarray(fitness)
        if fitness.shape != (self.population,) or not np.isfinite(fitness).all():
            raise ValueError(f"fitness must be {self.population} finite values")
        order = rank(rng_for(self.seed, state.generation, SELECT), fitness)
        elites = state.population[order[: self.elites]]
        nxt = offspring(elites, self.seed, state.generation, self.mutation, 0, self.population)
        assert nxt.shape == (self.population, GENOME_LEN)
        return GAState(state.generation + 1, nxt, elites), order
