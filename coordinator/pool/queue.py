"""Hand out batches of work in leased items, balanced by demand (no transport in here).

A batch is `n` units (genomes of a generation, or episodes of a sweep) cut into items when a
worker asks, sized so each item takes about `target_s` (longer in a pool so large that items of
that size would come faster than one coordinator serves them) and the end of the work is split
finely (guided self-scheduling: never more than remaining / (2 x workers)).  Several batches
may be open at once (the runs of a study, a sweep beside them): their items interleave, new
ranges taken from the open batches in turn, so one batch's tail is filled by another's work.  Every item is
leased to one worker with an unguessable token that only that worker receives; a result or an
error counts only with the token of a lease that is still out.  The lease returns to the queue
when the worker's liveliness token disappears or the lease times out.  When nothing is left to
hand out, an item that has been out far longer than usual is handed out a second time (a
straggler), and the first result wins.

Time is the coordinator's own: an item's duration is measured from its lease to its result; a
worker's report of its compute time is believed only up to that.
"""
from __future__ import annotations

import hmac
import math
import secrets
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common.wire.envelope import LEASE_BYTES, Item, Result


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
    copies: int = 1


@dataclass
class ChunkPolicy:
    target_s: float = 0.25  # wanted compute time of one item...
    items_per_s: float = 2000.0  # ...but longer with many workers: one coordinator serves about
    # 2,500 items/s (docs/PERFORMANCE.md), so past target_s x this many workers, items grow with
    # the pool (a thousand workers: 0.5 s items) and the coordinator does not become the limit
    min_units: int = 4  # (the last item of a batch may be smaller)
    lease_min_s: float = 30.0  # a lease lasts at least this long...
    lease_factor: float = 20.0  # ...or this many times the expected item time
    straggler_factor: float = 3.0  # duplicate an item out this many times longer than expected
    straggler_min_s: float = 1.0


@dataclass
class BatchStats:
    items: int = 0
    requeued: int = 0
    duplicates: int = 0
    ignored: int = 0  # results for unknown, finished or other batches' items
    refused: int = 0  # results or errors without the token of their lease
    agent_steps: int = 0
    compute_s: float = 0.0  # seconds spent on accepted items (worker reports, capped by our clock)


class Batch:
    """One batch of `n` units of payload `kind`.  `body(start, count) -> bytes` encodes the
    payload of an item; `absorb(start, count, body)` decodes and stores a result body (called
    once per range) and raises ValueError to refuse it.  Items hold at most `max_units`.
    `stream` names the batches whose units cost alike (one run's generations), so that the
    unit time measured on one sizes the items of the next.  `blobs` (digest -> bytes) are the
    shared data its items name instead of carrying (a generation's parents): the job serves them
    to workers that lack them, for as long as the batch is open.  The queue gives the batch its id."""

    def __init__(self, n: int, kind: str, body: Callable, absorb: Callable, max_units: int = 100_000,
                 stream: str | None = None, blobs: dict | None = None):
        self.id = 0
        self.blobs = dict(blobs or {})  # digest -> bytes the items refer to; served while the batch is open
        self.n = n
        self.kind = kind
        self.body = body
        self.absorb = absorb
        self.max_units = max(1, int(max_units))
        self.stream = stream or kind
        self.work = 0  # agent-steps of accepted results
        self.items = 0
        self.requeued = 0
        self.next_start = 0
        self.retry: list[tuple[int, int]] = []
        self.failures: dict[int, set] = {}  # range start -> the workers that could not compute it
        self.error: str | None = None  # set when a range failed on MAX_FAILURES different workers
        self.done = np.zeros(n, dtype=bool)
        self.n_done = 0

    @property
    def finished(self) -> bool:
        return self.n_done == self.n


MAX_FAILURES = 3  # different workers failing on one range: the range itself is bad, give up
MAX_WORKER_ERRORS = 3  # errors from one worker without a success in between: that worker is bad, drop it


class WorkQueue:
    def __init__(self, job: str, policy: ChunkPolicy | None = None):
        self.job = job
        self.policy = policy or ChunkPolicy()
        self.batches: dict[int, Batch] = {}  # open batches by id
        self.leases: dict[int, Lease] = {}
        self.next_item = 1
        self.next_batch = 1
        self.unit_s: dict[str, float] = {}  # measured seconds per unit of each stream (moving average)
        self.stats = BatchStats()
        self.workers: set[str] = set()  # alive (liveliness)
        self.errors: dict[str, int] = {}  # worker -> errors since its last accepted result
        self.dropped: set[str] = set()  # workers whose items failed repeatedly: they get no more
        self._turn = 0  # round robin over open batches

    # ----------------------------------------------------------------- batches
    def start(self, batch: Batch) -> Batch:
        """Open `batch` (it gets its id); returns it."""
        batch.id = self.next_batch
        self.next_batch += 1
        self.batches[batch.id] = batch
        return batch

    def close(self, batch: Batch) -> None:
        """Forget `batch` (finished or abandoned) and its leases."""
        self.batches.pop(batch.id, None)
        for k in [k for k, v in self.leases.items() if v.batch is batch]:
            del self.leases[k]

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

    def _open(self) -> list[Batch]:
        """Open batches with work, starting at the one whose turn it is."""
        bs = [b for b in self.batches.values() if not b.finished and b.error is None]
        if not bs:
            return bs
        k = self._turn % len(bs)
        return bs[k:] + bs[:k]

    def _chunk(self, b: Batch, fresh: int) -> int:
        """Units for the next item of `b`: about `target_s` of work, but never more than
        fresh / (2 x workers) (fresh: units of every open batch not handed out yet), so the
        end of the work is cut finely."""
        p = self.policy
        share = math.ceil(fresh / (2 * max(1, len(self.workers))))
        unit = self.unit_s.get(b.stream)
        size = share if unit is None else max(1, int(self.target_s() / unit))
        return min(max(p.min_units, min(size, share)), b.max_units, b.n - b.next_start)

    def target_s(self) -> float:
        """The compute time wanted of one item: the policy's, or more when the pool is so large
        that items of that size would come faster than `items_per_s`."""
        return max(self.policy.target_s, len(self.workers) / self.policy.items_per_s)

    def _expected_s(self, b: Batch, count: int) -> float:
        return self.unit_s.get(b.stream, 0.0) * count

    def request(self, worker: str, now: float) -> bytes | None:
        """The next item for `worker` (an encoded Item), or None when there is nothing to hand out."""
        open_ = self._open()
        if not open_ or worker in self.dropped:
            return None
        self.workers.add(worker)
        copies = 1
        b = next((b for b in open_ if b.retry), None)
        if b is not None:
            start, count = b.retry.pop(0)
        else:
            b = next((b for b in open_ if b.next_start < b.n), None)
            if b is not None:
                count = self._chunk(b, sum(x.n - x.next_start for x in open_))
                start = b.next_start
                b.next_start += count
                self._turn += 1
            else:
                lease = self._straggler(now, worker)
                if lease is None:
                    return None
                b, start, count = lease.batch, lease.start, lease.count
                lease.copies = copies = 2  # neither the original nor the copy is copied again
                self.stats.duplicates += 1
        item = self.next_item
        self.next_item += 1
        p = self.policy
        token = secrets.token_bytes(LEASE_BYTES)  # a capability, not a model draw: never seeded
        self.leases[item] = Lease(item, b, start, count, worker, token, now,
                                  now + max(p.lease_min_s, p.lease_factor * self._expected_s(b, count)), copies)
        self.stats.items += 1
        b.items += 1
        return Item(self.job, item, b.id, token, b.kind, b.body(start, count)).encode()

    def _straggler(self, now: float, worker: str) -> Lease | None:
        p = self.policy
        best = None
        for lease in self.leases.values():
            if lease.copies > 1 or lease.worker == worker or lease.batch.done[lease.start]:
                continue
            late = max(p.straggler_min_s, p.straggler_factor * self._expected_s(lease.batch, lease.count))
            if now - lease.issued > late and (best is None or lease.issued < best.issued):
                best = lease
        return best

    def _lease_of(self, res: Result) -> Lease | None:
        """The lease `res` answers, if it carries that lease's token and its batch is open."""
        lease = self.leases.get(res.item)
        if lease is None or res.batch != lease.batch.id or lease.batch.id not in self.batches:
            self.stats.ignored += 1
            return None
        if not hmac.compare_digest(lease.token, res.lease):
            self.stats.refused += 1
            return None
        return lease

    def result(self, res: Result, now: float) -> bool:
        """Store a result; False (not used) if it is unknown, stale, forged, a duplicate or invalid."""
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        rng = slice(lease.start, lease.start + lease.count)
        if b.done[rng].all():
            self.stats.ignored += 1
            del self.leases[res.item]
            return False
        try:
            b.absorb(lease.start, lease.count, res.body)
        except ValueError:
            self.stats.ignored += 1
            self._drop_lease(res.item, requeue=True)
            return False
        del self.leases[res.item]
        b.done[rng] = True
        b.n_done += lease.count
        b.work += int(res.work)
        self.errors.pop(lease.worker, None)
        self.stats.agent_steps += int(res.work)
        elapsed = min(float(res.elapsed_s), max(0.0, now - lease.issued))
        self.stats.compute_s += elapsed
        if elapsed > 0 and lease.count:
            per = elapsed / lease.count
            old = self.unit_s.get(b.stream)
            self.unit_s[b.stream] = per if old is None else 0.7 * old + 0.3 * per
        # copies of the same range still out are now pointless
        for other in [k for k, v in self.leases.items() if v.batch is b and v.start == lease.start]:
            del self.leases[other]
        return True

    def fail(self, res: Result) -> bool:
        """The lease holder could not compute its item: requeue it.  A worker that fails
        MAX_WORKER_ERRORS times in a row is dropped (it gets no more items); the batch is given
        up only when one range has failed on MAX_FAILURES different workers.  False if the
        error is not the holder's."""
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        failed = b.failures.setdefault(lease.start, set())
        failed.add(lease.worker)
        if len(failed) >= MAX_FAILURES and b.error is None:
            b.error = (f"units {lease.start}..{lease.start + lease.count - 1} failed on workers "
                       f"{MAX_FAILURES} times; last error: {res.error}")
        self.errors[lease.worker] = self.errors.get(lease.worker, 0) + 1
        self._drop_lease(res.item, requeue=True)
        if self.errors[lease.worker] >= MAX_WORKER_ERRORS:
            self.drop_worker(lease.worker)
        return True

    def drop_worker(self, worker: str) -> None:
        """No more items for `worker`; its leases go back to the queue."""
        self.dropped.add(worker)
        self.worker_gone(worker)

    def _drop_lease(self, item: int, requeue: bool) -> None:
        lease = self.leases.pop(item, None)
        if lease is None:
            return
        b = lease.batch
        others = any(v.batch is b and v.start == lease.start for v in self.leases.values())
        if requeue and not others and not b.done[lease.start]:
            b.retry.append((lease.start, lease.count))
            b.requeued += 1
            self.stats.requeued += 1

    # ----------------------------------------------------------------- faults
    def worker_gone(self, worker: str) -> int:
        """Requeue every item leased to `worker`; returns how many."""
        self.workers.discard(worker)
        mine = [k for k, v in self.leases.items() if v.worker == worker]
        before = self.stats.requeued
        for k in mine:
            self._drop_lease(k, requeue=True)
        return self.stats.requeued - before

    def expire(self, now: float) -> int:
        """Requeue leases past their deadline; returns how many."""
        late = [k for k, v in self.leases.items() if v.deadline < now]
        before = self.stats.requeued
        for k in late:
            self._drop_lease(k, requeue=True)
        return self.stats.requeued - before
