"""What the work queue (queue.py) and its checks (checks.py) share: a batch of work and its
accepted results, a lease, the queue's policy and counters, and the in-process evaluator a
client gives its batches.  No transport in here: the pool knows envelopes, not T-mazes."""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .settings import ITEMS_PER_S, PoolSettings

COORDINATOR = "the coordinator"  # who confirmed a result that the job computed itself


class Evaluator:
    """What the coordinator needs to compute items itself (given by the client: the pool knows
    envelopes, not T-mazes).  `compute(kind, body, fetch) -> (result body, agent-steps)` is the worker's
    own compute function; `compute_units(kind, bodies, fetch) -> [result body]` computes several
    one-unit items (a generation's elites) as `compute` would each (here: one by one; a client's
    evaluator may compute them at once); `units(kind, result body) -> [bytes]` splits a result
    into one comparable value per unit."""

    def compute(self, kind: str, body: bytes, fetch) -> tuple[bytes, int]:
        raise NotImplementedError

    def compute_units(self, kind: str, bodies: list[bytes], fetch) -> list[bytes]:
        return [self.compute(kind, body, fetch)[0] for body in bodies]

    def units(self, kind: str, body: bytes) -> list[bytes]:
        raise NotImplementedError


@dataclass
class Lease:
    item: int
    batch: "Batch"
    start: int
    count: int
    worker: str
    token: bytes
    issued: float
    deadline: float
    check: bool = False  # a second opinion on a range already accepted


@dataclass
class ItemPolicy:
    """How a queue cuts, leases and checks items: the pool settings' item time and re-check
    share (`of`), and the queue's own constants."""

    target_s: float = PoolSettings.item_seconds  # wanted compute time of one item...
    items_per_s: float = ITEMS_PER_S  # ...but longer with many workers: past target_s x this many
    # workers, items grow with the pool (a thousand workers: 0.5 s items) and the coordinator,
    # which serves about this many items a second, does not become the limit
    min_units: int = 4  # (the last item of a batch may be smaller)
    tail_s: float = 0.004  # a worker that has delivered gets no item of less compute than this, nor one that
    # leaves less than this of its batch behind (the rest goes with it): an item's own cost, a round trip and its
    # decoding, is about a millisecond, so smaller ones cost more than they balance
    lease_min_s: float = 30.0  # a lease lasts at least this long...
    lease_factor: float = 20.0  # ...or this many times the expected item time
    straggler_factor: float = 3.0  # copy an item out this many times longer than expected
    straggler_min_s: float = 1.0
    max_copies: int = 3  # leases of one range at once
    max_held: int = 4  # items one worker that has delivered may hold (a new identity: 1)
    new_share: int = 32  # an identity that has delivered nothing gets at most remaining / (2 x this) units:
    # hoarders present when a generation starts hold little of it, and honest newcomers prove themselves fast
    suspend_s: float = 60.0  # no items for this long (doubling) once expired leases use up the allowance
    recheck: float = PoolSettings.recheck  # fraction of an identity's ranges computed again once it is trusted
    probation: int = PoolSettings.probation  # an identity's results are all verified until this many have been
    check_wait_s: float = 2.0  # a second opinion no other worker took this long, in a batch with
    # nothing else left, is computed by the coordinator (at once when no other worker has delivered lately)
    active_s: float = 5.0  # a worker seen this recently may still take a second opinion

    @classmethod
    def of(cls, pool: PoolSettings) -> "ItemPolicy":
        """The policy of a job whose pool settings are `pool`."""
        return cls(target_s=pool.item_seconds, recheck=pool.recheck, probation=pool.probation)


@dataclass
class QueueStats:
    items: int = 0
    requeued: int = 0
    duplicates: int = 0  # backup and straggler copies
    ignored: int = 0  # results for unknown, finished or other batches' items
    refused: int = 0  # results or errors without the token of their lease, or from a quarantined worker
    agent_steps: int = 0
    compute_s: float = 0.0  # seconds spent on accepted items (worker reports, capped by our clock)
    rechecks: int = 0  # second opinions leased
    confirmed: int = 0  # ranges a trusted worker computed the same
    mismatches: int = 0  # results that differed from another's
    evaluated: int = 0  # ranges and units the coordinator computed itself


@dataclass
class Accepted:
    """The result a range was absorbed with, and who gave and confirmed it."""

    count: int
    body: bytes
    agent_steps: int
    worker: str
    confirmed: str | None = None  # the trusted worker that computed the same, or COORDINATOR


class Batch:
    """One batch of `n` units of payload `kind`.  `body(start, count) -> bytes` encodes the
    payload of an item; `absorb(start, count, body)` decodes and stores a result body and raises
    ValueError to refuse it; it is called once per range, and again with the true result when the
    first is found false (it must overwrite).  Items hold at most `max_units`.
    `stream` names the batches whose units cost alike (one run's generations), so that the
    unit time measured on one sizes the items of the next.  `blobs` (digest -> bytes) are the
    shared data its items name instead of carrying (a generation's parents): the job serves them
    to workers that lack them, for as long as the batch is open.  `evaluator` computes items in
    the coordinator (an Evaluator; without one nothing is re-checked and a range failing on
    MAX_FAILURES workers gives the batch up); `critical()` names the units whose results matter
    most (a generation's elites), computed again by the coordinator once every unit is in.
    The queue gives the batch its id."""

    def __init__(self, n: int, kind: str, body: Callable, absorb: Callable, max_units: int = 100_000,
                 stream: str | None = None, blobs: dict | None = None, evaluator: Evaluator | None = None,
                 critical: Callable | None = None):
        self.id = 0
        self.blobs = dict(blobs or {})  # digest -> bytes the items refer to; served while the batch is open
        self.n = n
        self.kind = kind
        self.body = body
        self.absorb = absorb
        self.evaluator = evaluator
        self.critical = critical
        self.max_units = max(1, int(max_units))
        self.stream = stream or kind
        self.agent_steps = 0  # of the accepted results
        self.simulated = 0  # agent-steps the workers computed for it (display; an item computed here counts its own)
        self.items = 0
        self.requeued = 0
        self.next_start = 0
        self.retry: list[tuple[int, int]] = []
        self.failures: dict[int, list] = {}  # range start -> the workers that reported it could not be computed
        self.error: str | None = None  # set when a range cannot be computed
        self.done = np.zeros(n, dtype=bool)
        self.n_done = 0
        self.accepted: dict[int, Accepted] = {}  # range start -> its accepted result
        self.checks: list[list] = []  # [start, count, since]: ranges waiting for a second opinion to be leased
        self.checking: set[int] = set()  # range starts whose second opinion is queued or out
        self.critical_ok = critical is None  # the critical units were confirmed by the coordinator
        self.unverified: dict[str, list[tuple[int, int]]] = {}  # set when it closes: the ranges of identities the
        # job did not start that no trusted computation confirmed, by identity (a client can audit them later)

    @property
    def finished(self) -> bool:
        return self.n_done == self.n and not self.checking and self.critical_ok

    def fetch(self, digest: bytes) -> bytes:
        data = self.blobs.get(digest)
        if data is None:
            raise ValueError(f"blob {digest.hex()[:16]}... is not one of the batch's")
        return data

    def range_of(self, unit: int) -> int | None:
        """The start of the accepted range holding `unit`."""
        starts = sorted(self.accepted)
        k = bisect.bisect_right(starts, unit) - 1
        if k < 0 or unit >= starts[k] + self.accepted[starts[k]].count:
            return None
        return starts[k]
