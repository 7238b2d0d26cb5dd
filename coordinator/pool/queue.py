"""Hand out batches of work in leased items, balanced by demand (no transport in here).

A batch is `n` units (genomes of a generation, or episodes of a sweep) cut into items when a
worker asks, sized so each item takes about `target_s` (longer in a pool so large that items of
that size would come faster than one coordinator serves them) and the end of the work is split
finely (guided self-scheduling: never more than remaining / (2 x workers)).  Several batches
may be open at once (the runs of a study, a sweep beside them): their items interleave, new
ranges taken from the open batches in turn, so one batch's tail is filled by another's work.  Every item is
leased to one worker with an unguessable token that only that worker receives; a result or an
error counts only with the token of a lease that is still out.  The lease returns to the queue
when the liveliness token of the identity that holds it disappears (the server watches them) or
the lease times out.

Workers are the identities the job gave them (coordinator/pool/identities.py), and what one may
hold depends on what it has delivered (peers.py): an identity that has delivered nothing gets a
copy of a range a trusted or proven worker holds (nobody waits for it), or, when none holds one,
one small item (at most remaining / (2 x new_share) units); what it took and never answered
counts against it until the lease's deadline (`take_back`).  When nothing is left to hand out but
leased items, any worker gets a backup copy of an item only unproven identities hold, and one
that has delivered a copy of one out far longer than usual (a straggler; copies.py chooses); the
first result wins.  Second opinions go to the workers the job started (trusted) only.  Which
results are computed again, and what a difference does, is checks.py's: this file schedules,
that one defends, and they meet in a narrow interface (checks.LeaseBook, which the queue
implements).

Time is the coordinator's own: an item's duration is measured from its lease to its result; a
worker's report of its compute time is believed only up to that.
"""
from __future__ import annotations

import hmac
import math
import secrets
from typing import Callable

from common.wire.envelope import LEASE_BYTES, Item, Result

from .batch import Accepted, Batch, ItemPolicy, Lease, QueueStats
from .checks import Checks
from .copies import backup, shadow
from .peers import Peers

MAX_FAILURES = 3  # error reports for one range: the coordinator computes it itself
MAX_WORKER_ERRORS = 3  # errors from one worker without a success in between: that worker is bad, drop it


class ItemSizer:
    """How many units an item holds: about `target_s` of work at the unit time measured on its
    stream, never more than remaining / (2 x workers) of the open batches' work."""

    def __init__(self, policy: ItemPolicy, pool_size: Callable[[], int]):
        self.policy, self.pool_size = policy, pool_size
        self.unit_s: dict[str, float] = {}  # measured seconds per unit of each stream (moving average)

    def units(self, b: Batch, fresh: int, new: bool = False) -> int:
        """Units for the next item of `b` (fresh: units of every open batch not handed out yet),
        for an identity that has delivered nothing if `new`.  For one that has, once the unit
        time is measured: at least `tail_s` of work, and the whole rest of the batch when less
        than `tail_s` of it would be left."""
        p = self.policy
        share = self.new_cap(fresh) if new else math.ceil(fresh / (2 * self.pool_size()))
        unit = self.unit_s.get(b.stream)
        size = share if unit is None else max(1, int(self.target_s() / unit))
        rest = b.n - b.next_start
        n = min(max(p.min_units, min(size, share)), b.max_units, rest)
        if unit is not None and not new:
            floor = math.ceil(p.tail_s / unit)
            n = min(max(n, floor), b.max_units, rest)
            if rest - n < floor:
                n = min(rest, b.max_units)
        return n

    def new_cap(self, fresh: int) -> int:
        """The most units an identity that has delivered nothing gets of `fresh` units."""
        return max(self.policy.min_units, math.ceil(fresh / (2 * max(self.pool_size(), self.policy.new_share))))

    def target_s(self) -> float:
        """The compute time wanted of one item: the policy's, or more when the pool is so large
        that items of that size would come faster than `items_per_s`."""
        return max(self.policy.target_s, self.pool_size() / self.policy.items_per_s)

    def expected_s(self, b: Batch, count: int) -> float:
        return self.unit_s.get(b.stream, 0.0) * count

    def measure(self, stream: str, elapsed: float, count: int) -> None:
        """An item of `count` units of `stream` took `elapsed` seconds."""
        if elapsed > 0 and count:
            per = elapsed / count
            old = self.unit_s.get(stream)
            self.unit_s[stream] = per if old is None else 0.7 * old + 0.3 * per


class WorkQueue:
    """Open batches, the leases out on them, and what each identity may hold (`peers`); the
    checks of what comes back are `checks`'s (checks.py), told through the LeaseBook methods
    (`holders`, `remove`, `credit`, `requeue`, `drop_leases_of`)."""

    def __init__(self, job: str, policy: ItemPolicy | None = None, events=None):
        self.job = job
        self.policy = policy or ItemPolicy()
        self.events = events or (lambda kind, **kw: None)
        self.batches: dict[int, Batch] = {}  # open batches by id
        self.leases: dict[int, Lease] = {}
        self.ranges: dict[tuple[int, int], set[int]] = {}  # (batch id, start) -> items leased on it
        self.next_item = 1
        self.next_batch = 1
        self.sizer = ItemSizer(self.policy, self.pool_size)
        self.stats = QueueStats()
        self.workers: set[str] = set()  # alive (liveliness tokens): sizes the items
        self.peers = Peers(self.policy)
        # (the server sets `events` after this: the checks write through whatever it is then)
        self.checks = Checks(self, self.peers, self.policy, self.stats, lambda kind, **kw: self.events(kind, **kw))
        self._turn = 0  # round robin over open batches
        self.now = 0.0  # the latest time the queue was told

    def trust(self, worker: str) -> None:
        """`worker` is one this job started itself (given its identity at its start): its results
        are neither checked nor its critical units computed again."""
        self.peers.trusted.add(worker)

    def quarantine(self, worker: str, why: str) -> None:
        self.checks.quarantine(worker, why)

    def settle(self, now: float) -> None:
        """Finish the checks of every batch whose units are all in (Checks.settle)."""
        self.now = now
        self.checks.settle(now)

    # ----------------------------------------------------------------- batches
    def start(self, batch: Batch) -> Batch:
        """Open `batch` (it gets its id); returns it."""
        batch.id = self.next_batch
        self.next_batch += 1
        self.batches[batch.id] = batch
        return batch

    def close(self, batch: Batch) -> None:
        """Forget `batch` (finished or abandoned) and its leases; name in `batch.unverified` the
        ranges that identities the job did not start gave and no trusted computation confirmed."""
        if self.batches.pop(batch.id, None) is not None:
            for start, acc in sorted(batch.accepted.items()):  # (what the coordinator computed is confirmed)
                if acc.confirmed is None and acc.worker not in self.peers.trusted:
                    batch.unverified.setdefault(acc.worker, []).append((start, acc.count))
        for k in [k for k, v in self.leases.items() if v.batch is batch]:
            self.take_back(k)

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

    def pool_size(self) -> int:
        """The workers items are cut for: liveliness tokens or identities that have delivered,
        whichever are more (identities that never delivered do not count)."""
        return max(1, len(self.workers), len(self.peers.delivering))

    # ----------------------------------------------------------------- leases (the LeaseBook)
    def _add(self, lease: Lease) -> None:
        self.leases[lease.item] = lease
        self.ranges.setdefault((lease.batch.id, lease.start), set()).add(lease.item)
        self.peers.of(lease.worker).held += 1

    def remove(self, item: int) -> Lease | None:
        lease = self.leases.pop(item, None)
        if lease is None:
            return None
        key = (lease.batch.id, lease.start)
        held = self.ranges.get(key)
        if held is not None:
            held.discard(item)
            if not held:
                del self.ranges[key]
        p = self.peers.records.get(lease.worker)
        if p is not None:
            p.held = max(0, p.held - 1)
        return lease

    def take_back(self, item: int) -> Lease | None:
        """Remove a lease whose range is done without its holder's result (if the holder never
        delivered, it still counts against it for a while: Peers.owe)."""
        lease = self.remove(item)
        if lease is not None:
            self.peers.owe(lease)
        return lease

    def holders(self, b: Batch, start: int) -> list[Lease]:
        return [self.leases[k] for k in self.ranges.get((b.id, start), ())]

    def credit(self, worker: str, res: Result, lease: Lease, now: float) -> None:
        self.peers.delivered(worker)
        self.stats.agent_steps += int(res.agent_steps)
        elapsed = min(float(res.elapsed_s), max(0.0, now - lease.issued))
        self.stats.compute_s += elapsed
        self.sizer.measure(lease.batch.stream, elapsed, lease.count)

    def requeue(self, b: Batch, start: int, count: int) -> None:
        b.retry.append((start, count))
        b.requeued += 1
        self.stats.requeued += 1

    def drop_leases_of(self, worker: str) -> None:
        for k in [k for k, v in self.leases.items() if v.worker == worker]:
            self._drop_lease(k, requeue=True)

    # ----------------------------------------------------------------- handing out
    def request(self, worker: str, now: float, auth=None) -> bytes | None:
        """The next item for `worker` (an encoded Item, carrying `auth` if given), or None when
        there is nothing to hand out or the worker may hold no more."""
        self.now = now
        peer = self.peers.of(worker)
        peer.last_seen = now
        open_ = self._open()
        if not open_ or peer.held + peer.owed >= self.peers.allowance(worker, now):
            return None
        new = not self.peers.proven(worker)  # what it may take is bounded
        fresh = sum(x.n - x.next_start + sum(c for _, c in x.retry) for x in open_)
        check = False
        got = None
        if new:  # while trusted or proven workers hold ranges, a newcomer only copies one: nobody waits for it
            lease = shadow(self, worker)
            if lease is not None:
                got = (lease.batch, lease.start, lease.count)
                self.stats.duplicates += 1
        b = None if got is not None else next((b for b in open_ if b.retry), None)
        if b is not None:
            start, count = b.retry.pop(0)
            cap = self.sizer.new_cap(fresh) if new else count
            if count > cap:  # a newcomer takes the head of a requeued range; the rest waits for the next
                b.retry.insert(0, (start + cap, count - cap))
                count = cap
            got = (b, start, count)
        if got is None:  # second opinions go to trusted workers (Checks.wanted_of)
            got = self.checks.wanted_of(worker, open_)
            check = got is not None
        if got is None:
            b = next((b for b in open_ if b.next_start < b.n), None)
            if b is not None:
                count = self.sizer.units(b, sum(x.n - x.next_start for x in open_), new)
                got = (b, b.next_start, count)
                b.next_start += count
                self._turn += 1
        if got is None:
            lease = backup(self, now, worker, new)
            if lease is not None:
                got, check = (lease.batch, lease.start, lease.count), lease.check
                self.stats.duplicates += 1
        if got is None:
            return None
        b, start, count = got
        item = self.next_item
        self.next_item += 1
        p = self.policy
        token = secrets.token_bytes(LEASE_BYTES)  # a capability, not a model draw: never seeded
        self._add(Lease(item, b, start, count, worker, token, now,
                        now + max(p.lease_min_s, p.lease_factor * self.sizer.expected_s(b, count)), check))
        self.stats.items += 1
        self.stats.rechecks += check
        b.items += 1
        return Item(self.job, item, b.id, token, b.kind, b.body(start, count), auth=auth).encode()

    # ----------------------------------------------------------------- what comes back
    def _lease_of(self, res: Result) -> Lease | None:
        """The lease `res` answers, if it carries that lease's token and its batch is open."""
        lease = self.leases.get(res.item)
        if lease is None or res.batch != lease.batch.id or lease.batch.id not in self.batches:
            self.stats.ignored += 1
            return None
        if not hmac.compare_digest(lease.token, res.lease) or lease.worker in self.peers.liars:
            self.stats.refused += 1
            return None
        return lease

    def result(self, res: Result, now: float) -> bool:
        """Store a result; False (not used) if it is unknown, stale, forged, a duplicate or invalid."""
        self.peers.answered(res)
        if res.item in self.checks.outrun and res.item not in self.leases:
            return self.checks.late(res, now)
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        if lease.check:
            return self.checks.opinion(lease, res, now)
        rng = slice(lease.start, lease.start + lease.count)
        if b.done[rng].all():
            self.stats.ignored += 1
            self.remove(res.item)
            return False
        try:
            b.absorb(lease.start, lease.count, res.body)
        except ValueError:
            self.stats.ignored += 1
            self._drop_lease(res.item, requeue=True)
            return False
        self.remove(res.item)
        b.done[rng] = True
        b.n_done += lease.count
        b.agent_steps += int(res.agent_steps)
        b.simulated += int(res.simulated or res.agent_steps)
        b.accepted[lease.start] = Accepted(lease.count, bytes(res.body), int(res.agent_steps), lease.worker)
        self.credit(lease.worker, res, lease, now)
        self.checks.accepted(b, lease, now)
        return True

    def fail(self, res: Result) -> bool:
        """The lease holder could not compute its item: requeue it.  A worker that fails
        MAX_WORKER_ERRORS times in a row is dropped (it gets no more items).  A range reported
        failed MAX_FAILURES times is computed by the coordinator: an error there gives the batch
        up; a result is accepted and the reporters are quarantined.  False if the error is not
        the holder's."""
        self.peers.answered(res)
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        peer = self.peers.of(lease.worker)
        peer.errors += 1
        if lease.check:  # no second opinion from it: someone else gives it
            self.remove(lease.item)
            if lease.start in b.checking and not self.holders(b, lease.start):
                self.checks.want(b, lease.start, lease.count)
        else:
            failed = b.failures.setdefault(lease.start, [])
            failed.append(lease.worker)
            self._drop_lease(res.item, requeue=True)
            reports = len(failed) if b.evaluator is not None else len(set(failed))  # without an evaluator:
            # the old rule, different workers (identities cost nothing: never without one in this project)
            if reports >= MAX_FAILURES and b.error is None and not b.done[lease.start]:
                self.checks.failed(b, lease.start, lease.count, failed, res.error, MAX_FAILURES)
        if peer.errors >= MAX_WORKER_ERRORS:
            self.drop_worker(lease.worker)
        return True

    def drop_worker(self, worker: str) -> None:
        """No more items for `worker`; its leases go back to the queue."""
        self.peers.dropped.add(worker)
        self.worker_gone(worker)

    def _drop_lease(self, item: int, requeue: bool) -> None:
        lease = self.remove(item)
        if lease is None:
            return
        b = lease.batch
        if not requeue or self.holders(b, lease.start):
            return
        if lease.check:
            if lease.start in b.checking:
                self.checks.want(b, lease.start, lease.count)
        elif not b.done[lease.start]:
            self.requeue(b, lease.start, lease.count)

    # ----------------------------------------------------------------- faults
    def worker_gone(self, worker: str) -> int:
        """Requeue every item leased to `worker`; returns how many."""
        self.peers.delivering.discard(worker)
        before = self.stats.requeued
        self.drop_leases_of(worker)
        return self.stats.requeued - before

    def expire(self, now: float) -> int:
        """Requeue leases past their deadline (a strike against their holder); returns how many."""
        late = [k for k, v in self.leases.items() if v.deadline < now]
        self.peers.expire(now)
        before = self.stats.requeued
        for k in late:
            self.peers.strike(self.leases[k].worker, now)
            self._drop_lease(k, requeue=True)
        return self.stats.requeued - before
