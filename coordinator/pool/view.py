"""What the policies (sizing.py, handout.py, checks.py) may read of the queue: a read-only view.
They return decisions; the queue (queue.py), which owns the batches, the leases and the
identities' records, applies them."""
from __future__ import annotations

from typing import Iterator, Mapping, Protocol

from .batch import Batch, Lease
from .policy import ItemPolicy


class Standing(Protocol):
    """What the job knows of identities (peers.py's Peers, read only)."""

    trusted: set[str]
    liars: Mapping[str, str]

    def proven(self, worker: str) -> bool:
        """Trusted, or it has delivered a result."""

    def earned(self, worker: str) -> bool:
        """Past its probation."""

    def active(self, now: float) -> set[str]:
        """The trusted workers that could still give a second opinion."""


class QueueView(Protocol):
    policy: ItemPolicy
    peers: Standing
    batches: Mapping[int, Batch]  # the open batches by id

    def open_batches(self) -> list[Batch]:
        """Open batches with work, starting at the one whose turn it is."""

    def holders(self, b: Batch, start: int) -> list[Lease]:
        """The leases out on the range of `b` at `start`."""

    def holdings(self) -> Iterator[tuple[Batch, int, list[Lease]]]:
        """Every range of an open batch with leases out, with them."""

    def expected_s(self, b: Batch, count: int) -> float:
        """The compute time expected of `count` units of `b`."""
