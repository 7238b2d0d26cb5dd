"""What the coordinator's confirmation of a generation's elites costs (docs/PERFORMANCE.md, the
targets of issue 18): 10 one-genome offspring items, bred from evolved genomes kept under
docs/study/paper/runs, computed one by one (as before 6da6fd5), in one call
(`common/compute.py: compute_many`, as now) and in one call per half on 2 threads (measured, not
kept: it saves about 1 ms a generation).  Milliseconds per confirmation, best of 5 rounds of 20.

    python benchmarks/confirm_cost.py
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from common.compute import compute, compute_many
from common.evolve import arrangements, offspring
from common.model.genome import load_genome
from common.model.params import ModelParams
from common.wire.tmaze import OffspringPayload, digest, genome_bytes

ROOT = Path(__file__).resolve().parent.parent


def bodies_and_fetch():
    kept = sorted((ROOT / "docs/study/paper/runs").glob("default-*/best/*.npz"))[:10]
    parents = np.stack([np.asarray(load_genome(f)) for f in kept])
    blob = genome_bytes(parents)
    seed, gen = 5, 7
    shared = arrangements(seed, gen, 10, 30)
    bodies = []
    for u in range(10):
        row = offspring(parents, seed, gen - 1, 0.01, u, 1)
        bodies.append(OffspringPayload(digest(blob), 10, seed, gen - 1, 0.01, u, 1, digest(genome_bytes(row[-1])),
                                       shared, ModelParams(), None).encode())
    return bodies, {digest(blob): blob}.get


def best_ms(fn, rounds=5, n=20) -> float:
    fn()
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return 1e3 * best


def main() -> None:
    bodies, fetch = bodies_and_fetch()
    kind = OffspringPayload.kind
    halves = (bodies[:5], bodies[5:])
    with ThreadPoolExecutor(2) as pool:
        two = lambda: list(pool.map(lambda part: compute_many(kind, part, fetch), halves))  # noqa: E731
        alone = [compute(kind, b, fetch)[0] for b in bodies]
        assert compute_many(kind, bodies, fetch) == alone == [r for part in two() for r in part]
        rows = {"one by one": lambda: [compute(kind, b, fetch) for b in bodies],
                "in one call": lambda: compute_many(kind, bodies, fetch),
                "in one call per thread, 2 threads": two}
        for name, fn in rows.items():
            print(f"10 elites {name}: {best_ms(fn):.2f} ms")


if __name__ == "__main__":
    main()
