"""Hand out batches of work in leased items, balanced by demand (no transport in here).

A batch is `n` units (genomes of a generation, or episodes of a sweep) cut into items when a
worker asks.  Several batches may be open at once (the runs of a study, a sweep beside them):
their items interleave, new ranges taken from the open batches in turn, so one batch's tail is
filled by another's work.  Every item is leased to one worker with an unguessable token that
only that worker receives; a result or an error counts only with the token of a lease that is
still out.  The lease returns to the queue when the liveliness token of the identity that holds
it disappears (the server watches them) or the lease times out.

The WorkQueue owns the state: the open batches (each changed only through its own methods,
batch.py), the leases, the identities' records (peers.py) and the counters.  What to do is
decided by policies that read it (view.py) and return a decision, which the queue applies:
  sizing.py   how many units an item holds;
  handout.py  which range a worker gets (newcomers' copies, requeued ranges, second opinions, backups);
  peers.py    how many items an identity may hold;
  checks.py   which results are computed again, and what a difference does.

Time is the coordinator's own: an item's duration is measured from its lease to its result; a
worker's report of its compute time is believed only up to that.
"""
from __future__ import annotations

import secrets
from collections import Counter
from dataclasses import dataclass, fields

from common.wire.envelope import LEASE_BYTES, Item, Result

from .batch import Batch, Lease
from .checks import Checks
from .handout import CHECK, COPY, FRESH, RETRY, choose
from .leases import Leases
from .peers import Peers
from .policy import ItemPolicy
from .results import Results
from .sizing import ItemSizer


@dataclass(frozen=True)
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


class WorkQueue:
    """Open batches, the leases out on them, and what each identity may hold (`peers`)."""

    def __init__(self, job: str, policy: ItemPolicy | None = None, events=None):
        self.job = job
        self.policy = policy or ItemPolicy()
        self.events = events or (lambda kind, **kw: None)
        self.batches: dict[int, Batch] = {}  # open batches by id
        self.peers = Peers(self.policy)
        self.leases = Leases(self.peers)
        self.next_item = 1
        self.next_batch = 1
        self.sizer = ItemSizer(self.policy, self.pool_size)
        self.checks = Checks(self.policy)
        self.results = Results(self, self.checks, self.leases, self.peers, self.sizer, self.events)
        self.count: Counter = Counter()  # the handing out's share of QueueStats' fields
        self.workers: set[str] = set()  # alive (liveliness tokens: names anyone may declare): counted, never sizing
        self._turn = 0  # round robin over open batches

    @property
    def stats(self) -> QueueStats:
        both = self.count + self.results.count
        return QueueStats(**{f.name: both[f.name] for f in fields(QueueStats)}
                          | {"requeued": self.leases.requeued + both["requeued"]})

    def ignore(self) -> None:
        """A result for another job came (the server tells)."""
        self.count["ignored"] += 1

    def trust(self, worker: str) -> None:
        """`worker` is one this job started itself (given its identity at its start): its results
        are neither checked nor its critical units computed again."""
        self.peers.trust(worker)

    def alive(self, worker: str, alive: bool) -> None:
        """A worker's liveliness token came (or went)."""
        (self.workers.add if alive else self.workers.discard)(worker)

    # ----------------------------------------------------------------- batches (and the view, view.py)
    def start(self, batch: Batch) -> Batch:
        """Open `batch` (it gets its id); returns it."""
        batch.open(self.next_batch)
        self.next_batch += 1
        self.batches[batch.id] = batch
        return batch

    def close(self, batch: Batch) -> None:
        """Forget `batch` (finished or abandoned) and its leases; name in `batch.unverified` the
        ranges that identities the job did not start gave and no trusted computation confirmed."""
        if self.batches.pop(batch.id, None) is not None:
            batch.close(self.peers.trusted)
        for k in self.leases.items_of(batch):
            self.leases.take_back(k)

    def blob(self, digest: bytes) -> bytes | None:
        """A blob of an open batch, by its digest."""
        for b in self.batches.values():
            data = b.blobs.get(digest)
            if data is not None:
                return data
        return None

    @property
    def batch(self) -> Batch | None:
        """The open batch, when there is exactly one."""
        return next(iter(self.batches.values())) if len(self.batches) == 1 else None

    def open_batches(self) -> list[Batch]:
        bs = [b for b in self.batches.values() if not b.finished and b.error is None]
        if not bs:
            return bs
        k = self._turn % len(bs)
        return bs[k:] + bs[:k]

    def pool_size(self) -> int:
        """The workers items are cut for: the identities that have delivered, and the trusted
        ones (the job's own and its members) before they have.  Liveliness tokens and identities
        that never delivered do not count: anyone can make them by the hundred."""
        return max(1, self.peers.working())

    def holders(self, b: Batch, start: int) -> list[Lease]:
        return self.leases.holders(b, start)

    def holdings(self):
        return self.leases.holdings(self.batches)

    def expected_s(self, b: Batch, count: int) -> float:
        return self.sizer.expected_s(b, count)

    # ----------------------------------------------------------------- handing out
    def request(self, worker: str, now: float, ack=None) -> bytes | None:
        """The next item for `worker` (an encoded Item, carrying `ack` if given: Item.ack), or
        None when there is nothing to hand out or the worker may hold no more."""
        peer = self.peers.seen(worker, now)
        if peer.held + peer.owed >= self.peers.allowance(worker, now):
            return None
        c = choose(self, self.sizer, worker, now)
        if c is None:
            return None
        b = c.batch
        if c.how == COPY:
            b.copied()
            self.count["duplicates"] += 1
        elif c.how == RETRY:
            b.take_retry(c.count)
        elif c.how == CHECK:
            b.take_check(c.start)
        elif c.how == FRESH:
            b.take(c.count)
            self._turn += 1
        item = self.next_item
        self.next_item += 1
        p = self.policy
        token = secrets.token_bytes(LEASE_BYTES)  # a capability, not a model draw: never seeded
        deadline = now + max(p.lease_min_s, p.lease_factor * self.sizer.expected_s(b, c.count))
        self.leases.add(Lease(item, b, c.start, c.count, worker, token, now, deadline, c.check))
        self.count["items"] += 1
        self.count["rechecks"] += c.check
        return Item(self.job, item, b.id, token, b.kind, b.body(c.start, c.count), ack=ack).encode()

    # ----------------------------------------------------------------- what comes back (results.py)
    def result(self, res: Result, now: float) -> bool:
        """Store a result; False (not used) if it is unknown, stale, forged, a duplicate or invalid."""
        return self.results.result(res, now)

    def fail(self, res: Result) -> bool:
        """The lease holder could not compute its item (Results.fail); False if the error is not the holder's."""
        return self.results.fail(res)

    def settle(self, now: float) -> bool:
        """Finish the checks of every batch whose units are all in (Results.settle); whether any
        was computed."""
        return self.results.settle(now)

    def quarantine(self, worker: str, why: str) -> None:
        self.results.quarantine(worker, why)

    # ----------------------------------------------------------------- faults
    def worker_gone(self, worker: str) -> int:
        """Requeue every item leased to `worker`; returns how many."""
        self.peers.gone(worker)
        return self.leases.drop_of(worker, self.results.now)

    def expire(self, now: float) -> int:
        """Requeue leases past their deadline (a strike against their holder); returns how many."""
        return self.leases.expire(now)
