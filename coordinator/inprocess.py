"""The T-maze evaluator the pool's clients give their batches (coordinator/pool/queue.py,
`Evaluator`): the coordinator computes an item itself, with the workers' own compute function
(common/compute.py), to settle two results that differ, to confirm a generation's elites, or
when workers keep reporting that a range cannot be computed.  The pool knows envelopes only; this
is where it reaches the kernel, and `pool_client` the pool client every T-maze client uses."""
from __future__ import annotations

from common.wire.tmaze import EpisodesPayload, EpisodeOutcomes, GAScores

from .pool.client import PoolClient
from .pool.batch import Evaluator


class TMazeEvaluator(Evaluator):
    def compute(self, kind: str, body: bytes, fetch) -> tuple[bytes, int]:
        """(result body, agent-steps) of one item, as a worker computes it."""
        from common.compute import compute  # the kernel is loaded only when needed

        return compute(kind, body, fetch)

    def compute_units(self, kind: str, bodies: list[bytes], fetch) -> list[bytes]:
        """The result body of each one-unit item, computed together (common/compute.py)."""
        from common.compute import compute_many

        return compute_many(kind, bodies, fetch)

    def units(self, kind: str, body: bytes) -> list[bytes]:
        """A result body as one comparable value per unit (a genome's scores, an episode's outcome)."""
        if kind == EpisodesPayload.kind:
            r = EpisodeOutcomes.decode(body)
            return [f"{j},{s},{c},{p}".encode() for j, s, c, p in zip(r.judgment, r.steps, r.crashes, r.perceived)]
        return [row.tobytes() for row in GAScores.decode(body).scores]


EVALUATOR = TMazeEvaluator()


def pool_client(server=None) -> PoolClient:
    """The pool client of the T-maze work: on `server` (a PoolServer), or in this process."""
    return PoolClient(server, EVALUATOR)
