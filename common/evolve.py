"""The GA's seeded draws and its mutation, defined once (docs/MODEL.md section 7).

The coordinator's GA (coordinator/ga/ga.py) makes each generation with them; a worker rebuilds
any rows of a generation from its parents with the same draws (payload "ga-offspring",
common/wire/tmaze.py), so an item need not carry its genomes.  Pure numpy: no I/O, no state.
"""
from __future__ import annotations

import numpy as np

# purposes of the per-generation generators
INIT, ARRANGE, SELECT, MUTATE = 0, 1, 2, 3
MAX_MUTATION = 100.0  # the largest mutation scale a run or an item may ask for


def rng_for(seed: int, generation: int, purpose: int) -> np.random.Generator:
    """The generator of one purpose in one generation."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(generation), purpose]))


def offspring(parents: np.ndarray, seed: int, generation: int, scale: float, start: int, count: int) -> np.ndarray:
    """Rows start..start+count-1 of the generation bred from `parents` (the elites of
    `generation`, best first): row i < E (E = len(parents)) is parents[i] unchanged; row E + k is
    parents[k mod E] + U(-scale, scale) on every gene, drawn as row k of the mutation draws of
    `generation` (one double per gene, row after row: row k starts k x genes draws into the
    stream, where the generator is advanced to)."""
    parents = np.asarray(parents, dtype=np.float64)
    e, genes = parents.shape
    rows = np.empty((count, genes))
    keep = max(0, min(start + count, e) - start)  # elites among the rows
    rows[:keep] = parents[start:start + keep]
    k0 = max(start, e) - e  # first child among the rows
    n = count - keep
    if n > 0:
        rng = rng_for(seed, generation, MUTATE)
        rng.bit_generator.advance(k0 * genes)
        # parents[k mod E] + rng.uniform(-scale, scale) row by row, computed in place: uniform(lo, hi) is
        # lo + (hi - lo) * u for each double u of random(), and hi - lo = 2 * scale exactly, so these are the
        # same bits without the three temporaries of the population's size (their page faults were most of it)
        kids = rows[keep:]
        rng.random(out=kids)
        kids *= scale - (-scale)
        kids += -scale
        for r in range(min(e, n)):
            kids[r::e] += parents[(k0 + r) % e]
    return rows


ARRANGEMENTS = ("shared", "per-genome")  # the GA setting `arrangements` (docs/MODEL.md section 7)


def _draw(rng: np.random.Generator, trials: int, positions: int) -> dict:
    """One set: `trials` Positions for task 1, then task 2, then (L, R) pairs for task 3."""
    return {"task1": rng.integers(1, positions + 1, trials), "task2": rng.integers(1, positions + 1, trials),
            "task3": rng.integers(1, positions + 1, (trials, 2))}


def arrangements(seed: int, generation: int, trials: int, positions: int) -> dict:
    """The one set of token arrangements shared by every genome of `generation`."""
    return _draw(rng_for(seed, generation, ARRANGE), trials, positions)


def genome_arrangements(seed: int, generation: int, trials: int, positions: int, start: int, count: int) -> dict:
    """Each genome's own arrangements ("per-genome"): genome i of `generation` draws its set
    from (seed, generation, ARRANGE, i) alone, so any rows can be drawn alone, anywhere.
    Returns {"task1": (count, trials), "task2": (count, trials), "task3": (count, trials, 2)}."""
    sets = [_draw(np.random.default_rng(np.random.SeedSequence([int(seed), int(generation), ARRANGE, int(i)])),
                  trials, positions) for i in range(start, start + count)]
    return {k: np.stack([s[k] for s in sets]) if sets else np.zeros((0, trials) + ((2,) if k == "task3" else ()),
                                                                     np.int64)
            for k in ("task1", "task2", "task3")}
