"""Hand out batches of work in leased items, balanced by demand (no transport in here).

A batch is `n` units (genomes of a generation, or episodes of a sweep) cut into items when a
worker asks, sized so each item takes about `target_s` (longer in a pool so large that items of
that size would come faster than one coordinator serves them) and the end of the work is split
finely (guided self-scheduling: never more than remaining / (2 x workers)).  Several batches
may be open at once (the runs of a study, a sweep beside them): their items interleave, new
ranges taken from the open batches in turn, so one batch's tail is filled by another's work.  Every item is
leased to one worker with an unguessable token that only that worker receives; a result or an
error counts only with the token of a lease that is still out.  The lease returns to the queue
when the worker's liveliness token disappears or the lease times out.

No worker is trusted but the ones the job started itself (`trust`: identities given them at their
start, docs/DEPLOY.md, threat model), whose results are never checked.  Workers are the identities the job gave
them (coordinator/pool/server.py), and what one may hold depends on what it has delivered: a new
identity gets one item at a time, one whose leases expire fewer, then none for a while.  When
nothing is left to hand out but leased items, a worker that has delivered gets a backup copy of
an item only unproven identities hold, or of one out far longer than usual (a straggler); the
first result wins.  Results are checked: the first results of every identity, a fraction
(`recheck`) of every other range, chosen by a keyed hash of the range, are computed again on
another worker that has delivered, and a batch's critical units (a generation's elites) by the
coordinator itself, through the batch's in-process `evaluator`.  Two results that differ are
settled by that evaluator; whoever was wrong is quarantined (no more items, results refused) and
every result of its that an open batch uses is computed again.  A range whose items keep failing
is evaluated in process too: only an error there gives the batch up, and the workers that
reported errors for it are quarantined.  Evaluation is deterministic, so none of this changes a
result: an honest pool's results are those of one worker.

Time is the coordinator's own: an item's duration is measured from its lease to its result; a
worker's report of its compute time is believed only up to that.
"""
from __future__ import annotations

import bisect
import hashlib
import hmac
import logging
import math
import secrets
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from common.wire.envelope import LEASE_BYTES, Item, Result

from .settings import ITEMS_PER_S, PoolSettings

log = logging.getLogger("coordinator")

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
    lease_min_s: float = 30.0  # a lease lasts at least this long...
    lease_factor: float = 20.0  # ...or this many times the expected item time
    straggler_factor: float = 3.0  # copy an item out this many times longer than expected
    straggler_min_s: float = 1.0
    max_copies: int = 3  # leases of one range at once
    max_held: int = 4  # items one worker that has delivered may hold (a new identity: 1)
    suspend_s: float = 60.0  # no items for this long (doubling) once expired leases use up the allowance
    recheck: float = PoolSettings.recheck  # fraction of ranges computed again on another worker
    probation: int = 2  # the first results of every identity are all computed again
    check_wait_s: float = 2.0  # a second opinion no other worker took this long, in a batch with
    # nothing else left, is computed by the coordinator (at once when no other worker has delivered lately)
    active_s: float = 5.0  # a worker seen this recently may still take a second opinion

    @classmethod
    def of(cls, pool: PoolSettings) -> "ItemPolicy":
        """The policy of a job whose pool settings are `pool`."""
        return cls(target_s=pool.item_seconds, recheck=pool.recheck)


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
    confirmed: int = 0  # ranges two workers agreed on
    mismatches: int = 0  # results that differed from another's
    evaluated: int = 0  # ranges and units the coordinator computed itself


@dataclass
class Peer:
    """What the queue knows of one identity."""

    delivered: int = 0  # results accepted
    errors: int = 0  # errors since its last accepted result
    strikes: int = 0  # leases that expired since its last accepted result
    suspended_until: float = 0.0
    held: int = 0  # leases out now
    last_seen: float = -math.inf


@dataclass
class Accepted:
    """The result a range was absorbed with, and who gave and confirmed it."""

    count: int
    body: bytes
    agent_steps: int
    worker: str
    confirmed: str | None = None  # the worker that computed the same, or COORDINATOR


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


MAX_OUTRUN = 10_000  # outrun copies remembered (an unproven identity holds one item at a time)
MAX_FAILURES = 3  # error reports for one range: the coordinator computes it itself
MAX_WORKER_ERRORS = 3  # errors from one worker without a success in between: that worker is bad, drop it


class WorkQueue:
    def __init__(self, job: str, policy: ItemPolicy | None = None, events=None):
        self.job = job
        self.policy = policy or ItemPolicy()
        self.events = events or (lambda kind, **kw: None)
        self.batches: dict[int, Batch] = {}  # open batches by id
        self.leases: dict[int, Lease] = {}
        self.ranges: dict[tuple[int, int], set[int]] = {}  # (batch id, start) -> items leased on it
        self.next_item = 1
        self.next_batch = 1
        self.unit_s: dict[str, float] = {}  # measured seconds per unit of each stream (moving average)
        self.stats = QueueStats()
        self.workers: set[str] = set()  # alive (liveliness tokens): sizes the items
        self.delivering: set[str] = set()  # identities that delivered: sizes the items too
        self.peers: dict[str, Peer] = {}
        self.dropped: set[str] = set()  # workers whose items failed repeatedly: they get no more
        self.liars: dict[str, str] = {}  # quarantined workers -> why
        self.trusted: set[str] = set()  # workers this job started itself: none of their results is checked
        self._key = secrets.token_bytes(32)  # keys the choice of ranges to re-check (never seeded: it
        # changes no result, and no worker can tell which of its items will be checked)
        self._turn = 0  # round robin over open batches
        self._now = 0.0  # the latest time the queue was told
        self.outrun: OrderedDict[int, tuple[Lease, Accepted]] = OrderedDict()  # item -> an unproven
        # identity's copy whose range another worker delivered first, and what was accepted for it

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
            self._remove(k)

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

    def _item_units(self, b: Batch, fresh: int) -> int:
        """Units for the next item of `b`: about `target_s` of work, but never more than
        fresh / (2 x workers) (fresh: units of every open batch not handed out yet), so the
        end of the work is cut finely."""
        p = self.policy
        share = math.ceil(fresh / (2 * self.pool_size()))
        unit = self.unit_s.get(b.stream)
        size = share if unit is None else max(1, int(self.target_s() / unit))
        return min(max(p.min_units, min(size, share)), b.max_units, b.n - b.next_start)

    def target_s(self) -> float:
        """The compute time wanted of one item: the policy's, or more when the pool is so large
        that items of that size would come faster than `items_per_s`."""
        return max(self.policy.target_s, self.pool_size() / self.policy.items_per_s)

    def pool_size(self) -> int:
        """The workers items are cut for: liveliness tokens or identities that have delivered,
        whichever are more (identities that never delivered do not count)."""
        return max(1, len(self.workers), len(self.delivering))

    def _expected_s(self, b: Batch, count: int) -> float:
        return self.unit_s.get(b.stream, 0.0) * count

    # ----------------------------------------------------------------- identities
    def peer(self, worker: str) -> Peer:
        p = self.peers.get(worker)
        if p is None:
            p = self.peers[worker] = Peer()
        return p

    def forget(self, worker: str) -> None:
        """Drop what is known of an identity that holds nothing (the server's table is bounded)."""
        p = self.peers.get(worker)
        if p is not None and not p.held and worker not in self.liars:
            del self.peers[worker]
            self.delivering.discard(worker)

    def allowance(self, worker: str, now: float) -> int:
        """How many items `worker` may hold now: one for a new identity, `max_held` for one that
        has delivered, one less for every lease of it that expired since its last result, and
        none while it is suspended."""
        p = self.peer(worker)
        if worker in self.liars or worker in self.dropped or now < p.suspended_until:
            return 0
        base = 1 if p.delivered == 0 else self.policy.max_held
        return max(1, base - p.strikes)

    def _strike(self, worker: str, now: float) -> None:
        p = self.peer(worker)
        p.strikes += 1
        base = 1 if p.delivered == 0 else self.policy.max_held
        if p.strikes >= base:
            p.suspended_until = now + min(3600.0, self.policy.suspend_s * 2 ** (p.strikes - base))

    def _chosen(self, b: Batch, start: int, count: int) -> bool:
        """Whether the range is one of the `recheck` fraction computed twice: a keyed hash of its
        identity (batch, start, count), so the choice depends on no worker and no clock."""
        if self.policy.recheck <= 0:
            return False
        h = hmac.new(self._key, f"{b.id}:{start}:{count}".encode(), hashlib.sha256).digest()
        return int.from_bytes(h[:8], "little") < self.policy.recheck * 2.0 ** 64

    # ----------------------------------------------------------------- leases
    def _add(self, lease: Lease) -> None:
        self.leases[lease.item] = lease
        self.ranges.setdefault((lease.batch.id, lease.start), set()).add(lease.item)
        self.peer(lease.worker).held += 1

    def _remove(self, item: int) -> Lease | None:
        lease = self.leases.pop(item, None)
        if lease is None:
            return None
        key = (lease.batch.id, lease.start)
        held = self.ranges.get(key)
        if held is not None:
            held.discard(item)
            if not held:
                del self.ranges[key]
        p = self.peers.get(lease.worker)
        if p is not None:
            p.held = max(0, p.held - 1)
        return lease

    def _holders(self, b: Batch, start: int) -> list[Lease]:
        return [self.leases[k] for k in self.ranges.get((b.id, start), ())]

    def request(self, worker: str, now: float, auth=None) -> bytes | None:
        """The next item for `worker` (an encoded Item, carrying `auth` if given), or None when
        there is nothing to hand out or the worker may hold no more."""
        self._now = now
        self.peer(worker).last_seen = now
        open_ = self._open()
        if not open_ or self.peer(worker).held >= self.allowance(worker, now):
            return None
        proven = self.peer(worker).delivered > 0
        check = False
        got = None
        b = next((b for b in open_ if b.retry), None)
        if b is not None:
            got = (b, *b.retry.pop(0))
        if got is None and proven:  # second opinions go to workers that have delivered
            got = self._check_for(worker, open_)
            check = got is not None
        if got is None:
            b = next((b for b in open_ if b.next_start < b.n), None)
            if b is not None:
                count = self._item_units(b, sum(x.n - x.next_start for x in open_))
                got = (b, b.next_start, count)
                b.next_start += count
                self._turn += 1
        if got is None and proven:
            lease = self._backup(now, worker)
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
                        now + max(p.lease_min_s, p.lease_factor * self._expected_s(b, count)), check))
        self.stats.items += 1
        self.stats.rechecks += check
        b.items += 1
        return Item(self.job, item, b.id, token, b.kind, b.body(start, count), auth=auth).encode()

    def _check_for(self, worker: str, open_: list[Batch]):
        """A queued second opinion that `worker` may give (not on its own result)."""
        for b in open_:
            for k, (start, count, _) in enumerate(b.checks):
                acc = b.accepted.get(start)
                if acc is None or start not in b.checking:
                    continue
                if acc.worker != worker and all(v.worker != worker for v in self._holders(b, start)):
                    del b.checks[k]
                    return b, start, count
        return None

    def _backup(self, now: float, worker: str) -> Lease | None:
        """A lease to copy for `worker` (who has delivered) when nothing else is left: first the
        oldest range that only unproven identities hold (a hoarder cannot hold a batch back),
        then the oldest that has been out far longer than usual (a straggler)."""
        p = self.policy
        urgent = late = None
        for (bid, start), items in self.ranges.items():
            b = self.batches.get(bid)
            if b is None or b.error is not None or not items:
                continue
            holders = [self.leases[k] for k in items]
            first = min(holders, key=lambda v: v.issued)
            if first.check:
                acc = b.accepted.get(start)
                if start not in b.checking or acc is None or acc.worker == worker:
                    continue
            elif b.done[start]:
                continue
            if any(v.worker == worker for v in holders) or len(holders) >= p.max_copies:
                continue
            if not any(self.peer(v.worker).delivered for v in holders):
                if urgent is None or first.issued < urgent.issued:
                    urgent = first
            else:
                wait = max(p.straggler_min_s, p.straggler_factor * self._expected_s(b, first.count))
                if now - first.issued > wait and (late is None or first.issued < late.issued):
                    late = first
        return urgent or late

    def _lease_of(self, res: Result) -> Lease | None:
        """The lease `res` answers, if it carries that lease's token and its batch is open."""
        lease = self.leases.get(res.item)
        if lease is None or res.batch != lease.batch.id or lease.batch.id not in self.batches:
            self.stats.ignored += 1
            return None
        if not hmac.compare_digest(lease.token, res.lease) or lease.worker in self.liars:
            self.stats.refused += 1
            return None
        return lease

    # ----------------------------------------------------------------- results
    def result(self, res: Result, now: float) -> bool:
        """Store a result; False (not used) if it is unknown, stale, forged, a duplicate or invalid."""
        if res.item in self.outrun and res.item not in self.leases:
            return self._late(res, now)
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        if lease.check:
            return self._opinion(lease, res, now)
        rng = slice(lease.start, lease.start + lease.count)
        if b.done[rng].all():
            self.stats.ignored += 1
            self._remove(res.item)
            return False
        try:
            b.absorb(lease.start, lease.count, res.body)
        except ValueError:
            self.stats.ignored += 1
            self._drop_lease(res.item, requeue=True)
            return False
        self._remove(res.item)
        b.done[rng] = True
        b.n_done += lease.count
        b.agent_steps += int(res.agent_steps)
        b.simulated += int(res.simulated or res.agent_steps)
        b.accepted[lease.start] = Accepted(lease.count, bytes(res.body), int(res.agent_steps), lease.worker)
        peer = self.peer(lease.worker)
        self._credit(lease.worker, res, lease, now)
        others = self._holders(b, lease.start)
        wanted = b.evaluator is not None and lease.worker not in self.trusted and (
            peer.delivered <= self.policy.probation or self._chosen(b, lease.start, lease.count))
        if wanted:  # copies still out become the second opinion; else one is queued
            for v in others:
                v.check = True
            b.checking.add(lease.start)
            if not others:
                self._want_check(b, lease.start, lease.count, now)
        else:  # copies of the same range still out are now pointless
            for v in others:
                self._remove(v.item)
                if not self.peer(v.worker).delivered:  # its late result may still prove it
                    self.outrun[v.item] = (v, b.accepted[lease.start])
                    while len(self.outrun) > MAX_OUTRUN:
                        self.outrun.popitem(last=False)
        return True

    def _late(self, res: Result, now: float) -> bool:
        """A result for an unproven identity's copy that another worker's result outran.  Equal to
        the accepted one, it counts as delivered (else a far worker, whose every range a proven
        one copies and finishes first in short generations, would never be proven); the same as a
        second opinion while its batch is open, so a different one is settled by the coordinator.
        Returns False: the range was accepted already."""
        lease, acc = self.outrun[res.item]
        if not hmac.compare_digest(lease.token, res.lease) or res.batch != lease.batch.id or lease.worker in self.liars:
            self.stats.refused += 1  # (kept: a forgery cannot take the holder's credit away)
            return False
        del self.outrun[res.item]
        b = lease.batch
        if b.evaluator is not None and b.id in self.batches and b.accepted.get(lease.start) is acc:
            b.checking.add(lease.start)  # a second opinion (it confirms, or is settled)
            self._opinion(lease, res, now)
        elif bytes(res.body) == acc.body and int(res.agent_steps) == acc.agent_steps:
            self._credit(lease.worker, res, lease, now)
        else:
            self.stats.ignored += 1
        return False

    def _credit(self, worker: str, res: Result, lease: Lease, now: float) -> None:
        peer = self.peer(worker)
        peer.delivered += 1
        peer.errors = peer.strikes = 0
        self.delivering.add(worker)
        self.stats.agent_steps += int(res.agent_steps)
        elapsed = min(float(res.elapsed_s), max(0.0, now - lease.issued))
        self.stats.compute_s += elapsed
        if elapsed > 0 and lease.count:
            per = elapsed / lease.count
            old = self.unit_s.get(lease.batch.stream)
            self.unit_s[lease.batch.stream] = per if old is None else 0.7 * old + 0.3 * per

    def _opinion(self, lease: Lease, res: Result, now: float) -> bool:
        """A second opinion on an accepted range: the same result confirms it, another is settled
        by the coordinator's own evaluation."""
        b = lease.batch
        self._remove(lease.item)
        acc = b.accepted.get(lease.start)
        if acc is None or lease.start not in b.checking or acc.worker == lease.worker:
            self.stats.ignored += 1
            return False
        self._credit(lease.worker, res, lease, now)
        if bytes(res.body) == acc.body and int(res.agent_steps) == acc.agent_steps:
            acc.confirmed = lease.worker
            self.stats.confirmed += 1
            self._checked(b, lease.start)
            return True
        self.stats.mismatches += 1
        truth = self._evaluate(b, lease.start, lease.count, "two workers' results differ")
        if truth is None:
            return True
        body, agent_steps = truth
        if (body, agent_steps) != (acc.body, acc.agent_steps):
            first = acc.worker
            self._correct(b, lease.start, body, agent_steps)
            self.quarantine(first, f"its result for units {lease.start}..{lease.start + lease.count - 1} "
                                   f"of batch {b.id} differs from the coordinator's")
        else:  # the first was true: the range is settled
            acc.confirmed = COORDINATOR
            self._checked(b, lease.start)
        if (body, agent_steps) != (bytes(res.body), int(res.agent_steps)):
            self.quarantine(lease.worker, f"its second opinion on units {lease.start}..{lease.start + lease.count - 1} "
                                          f"of batch {b.id} differs from the coordinator's")
        return True

    def _want_check(self, b: Batch, start: int, count: int, now: float | None = None) -> None:
        """Queue a second opinion on an accepted range."""
        b.checking.add(start)
        if all(c[0] != start for c in b.checks):
            b.checks.append([start, count, self._now if now is None else now])

    def _self_check(self, b: Batch, start: int, count: int) -> None:
        """The second opinion on an accepted range, given by the coordinator itself."""
        truth = self._evaluate(b, start, count, "a second opinion")
        if truth is None:
            return
        acc = b.accepted[start]
        if truth != (acc.body, acc.agent_steps):
            self.stats.mismatches += 1
            worker = acc.worker
            self._correct(b, start, *truth)
            self.quarantine(worker, f"its result for units {start}..{start + count - 1} of batch {b.id} differs "
                                    f"from the coordinator's")
        else:
            acc.confirmed = COORDINATOR
            self._checked(b, start)

    def _checked(self, b: Batch, start: int) -> None:
        b.checking.discard(start)
        b.checks = [c for c in b.checks if c[0] != start]
        for v in self._holders(b, start):
            self._remove(v.item)

    def _evaluate(self, b: Batch, start: int, count: int, why: str) -> tuple[bytes, int] | None:
        """The range computed in process (the batch's evaluator); None, with the batch given up,
        if it cannot be computed here either."""
        self.stats.evaluated += 1
        try:
            body, agent_steps = b.evaluator.compute(b.kind, b.body(start, count), b.fetch)
        except Exception as exc:
            b.error = (f"units {start}..{start + count - 1} cannot be computed by the coordinator either "
                       f"({why}): {type(exc).__name__}: {exc}")
            return None
        return bytes(body), int(agent_steps)

    def _correct(self, b: Batch, start: int, body: bytes, agent_steps: int) -> None:
        """Replace an accepted range's result by the coordinator's own."""
        acc = b.accepted[start]
        try:
            b.absorb(start, acc.count, body)
        except ValueError as exc:
            b.error = f"units {start}..{start + acc.count - 1}: the coordinator's own result is refused: {exc}"
            return
        b.agent_steps += agent_steps - acc.agent_steps
        acc.body, acc.agent_steps, acc.confirmed = body, agent_steps, COORDINATOR
        self._checked(b, start)

    def trust(self, worker: str) -> None:
        """`worker` is one this job started itself (given its identity at its start): its results
        are neither checked nor its critical units computed again."""
        self.trusted.add(worker)

    def quarantine(self, worker: str, why: str) -> None:
        """`worker` gave a false result: it gets no more items, its results are refused, and every
        result of it that an open batch uses (not confirmed by the coordinator) is computed again."""
        if worker in self.liars:
            return
        self.liars[worker] = why
        log.error("worker %s is quarantined: %s", worker, why)
        self.events("liar", worker=worker, reason=why)
        self.delivering.discard(worker)
        redo = 0
        for b in self.batches.values():
            for start, acc in list(b.accepted.items()):
                if acc.worker == worker and acc.confirmed != COORDINATOR:
                    self._unaccept(b, start)
                    redo += 1
                elif acc.confirmed == worker:  # its word confirms nothing: ask someone else
                    acc.confirmed = None
                    if start not in b.checking:
                        self._want_check(b, start, acc.count)
        for k in [k for k, v in self.leases.items() if v.worker == worker]:
            self._drop_lease(k, requeue=True)
        if redo:
            self.events("recomputing", worker=worker, ranges=redo)

    def _unaccept(self, b: Batch, start: int) -> None:
        acc = b.accepted.pop(start)
        b.done[start:start + acc.count] = False
        b.n_done -= acc.count
        b.agent_steps -= acc.agent_steps
        b.critical_ok = b.critical is None
        self._checked(b, start)
        b.retry.append((start, acc.count))
        b.requeued += 1
        self.stats.requeued += 1

    def settle(self, now: float) -> None:
        """Finish the checks of every batch whose units are all in.  A second opinion that no
        other worker can give (none has delivered lately) or took for `check_wait_s` is computed
        by the coordinator.  Then the critical units (a generation's elites): each one not in a
        range two workers agreed on is computed by the coordinator and compared unit by unit; a
        difference quarantines the range's worker."""
        self._now = now
        active = None
        for b in list(self.batches.values()):
            if b.error is not None or b.n_done < b.n:
                continue
            for start, count, since in list(b.checks):
                acc = b.accepted.get(start)
                if acc is None or start not in b.checking or self._holders(b, start):
                    continue
                if active is None:  # workers that could still give a second opinion
                    active = {w for w, p in self.peers.items() if p.delivered and now - p.last_seen < self.policy.active_s
                              and w not in self.liars and w not in self.dropped}
                if not active - {acc.worker} or now - since > self.policy.check_wait_s:
                    self._self_check(b, start, count)
                    if b.error is not None:
                        return
            if b.critical_ok or b.checking or b.n_done < b.n:
                continue
            todo = []  # (unit, its range's start, the result accepted for it): critical, not confirmed
            for u in sorted({int(u) for u in b.critical()}):
                start = b.range_of(u)
                acc = b.accepted[start]
                if acc.confirmed is None and acc.worker not in self.trusted:
                    todo.append((u, start, acc))
            self.stats.evaluated += len(todo)
            try:  # all in one computation: the workers wait for it
                mine = b.evaluator.compute_units(b.kind, [b.body(u, 1) for u, _, _ in todo], b.fetch) if todo else []
                if len(mine) != len(todo):
                    raise ValueError(f"{len(mine)} results for {len(todo)} units")
                same = [b.evaluator.units(b.kind, one)[0] == b.evaluator.units(b.kind, acc.body)[u - start]
                        for (u, start, acc), one in zip(todo, mine)]
            except Exception as exc:
                units = ", ".join(str(u) for u, _, _ in todo)
                b.error = f"units {units} cannot be computed by the coordinator: {type(exc).__name__}: {exc}"
                return
            ok = True
            for (u, _, acc), equal in zip(todo, same):
                if not equal:
                    self.stats.mismatches += 1
                    self.quarantine(acc.worker, f"its result for unit {u} of batch {b.id}, a critical one, differs "
                                                f"from the coordinator's")
                    ok = False
                    break
            b.critical_ok = ok

    def fail(self, res: Result) -> bool:
        """The lease holder could not compute its item: requeue it.  A worker that fails
        MAX_WORKER_ERRORS times in a row is dropped (it gets no more items).  A range reported
        failed MAX_FAILURES times is computed by the coordinator: an error there gives the batch
        up; a result is accepted and the reporters are quarantined.  False if the error is not
        the holder's."""
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        peer = self.peer(lease.worker)
        peer.errors += 1
        if lease.check:  # no second opinion from it: someone else gives it
            self._remove(lease.item)
            if lease.start in b.checking and not self._holders(b, lease.start):
                self._want_check(b, lease.start, lease.count)
        else:
            failed = b.failures.setdefault(lease.start, [])
            failed.append(lease.worker)
            self._drop_lease(res.item, requeue=True)
            reports = len(failed) if b.evaluator is not None else len(set(failed))  # without an evaluator:
            # the old rule, different workers (identities cost nothing: never without one in this project)
            if reports >= MAX_FAILURES and b.error is None and not b.done[lease.start]:
                self._failed(b, lease.start, lease.count, failed, res.error)
        if peer.errors >= MAX_WORKER_ERRORS:
            self.drop_worker(lease.worker)
        return True

    def _failed(self, b: Batch, start: int, count: int, reporters: list, error: str) -> None:
        if b.evaluator is None:
            b.error = (f"units {start}..{start + count - 1} failed on workers {MAX_FAILURES} times; "
                       f"last error: {error}")
            return
        truth = self._evaluate(b, start, count, f"workers reported {len(reporters)} errors, the last: {error}")
        if truth is None:
            return
        body, agent_steps = truth
        try:
            b.absorb(start, count, body)
        except ValueError as exc:
            b.error = f"units {start}..{start + count - 1}: the coordinator's own result is refused: {exc}"
            return
        b.retry = [r for r in b.retry if r[0] != start]
        for v in self._holders(b, start):
            self._remove(v.item)
        b.done[start:start + count] = True
        b.n_done += count
        b.agent_steps += agent_steps
        b.simulated += agent_steps
        b.accepted[start] = Accepted(count, body, agent_steps, COORDINATOR, COORDINATOR)
        del b.failures[start]
        for w in dict.fromkeys(reporters):
            self.quarantine(w, f"reported that units {start}..{start + count - 1} of batch {b.id} cannot be "
                               f"computed; the coordinator computed them")

    def drop_worker(self, worker: str) -> None:
        """No more items for `worker`; its leases go back to the queue."""
        self.dropped.add(worker)
        self.worker_gone(worker)

    def _drop_lease(self, item: int, requeue: bool) -> None:
        lease = self._remove(item)
        if lease is None:
            return
        b = lease.batch
        others = bool(self._holders(b, lease.start))
        if not requeue or others:
            return
        if lease.check:
            if lease.start in b.checking:
                self._want_check(b, lease.start, lease.count)
        elif not b.done[lease.start]:
            b.retry.append((lease.start, lease.count))
            b.requeued += 1
            self.stats.requeued += 1

    # ----------------------------------------------------------------- faults
    def worker_gone(self, worker: str) -> int:
        """Requeue every item leased to `worker`; returns how many."""
        self.delivering.discard(worker)
        mine = [k for k, v in self.leases.items() if v.worker == worker]
        before = self.stats.requeued
        for k in mine:
            self._drop_lease(k, requeue=True)
        return self.stats.requeued - before

    def expire(self, now: float) -> int:
        """Requeue leases past their deadline (a strike against their holder); returns how many."""
        late = [k for k, v in self.leases.items() if v.deadline < now]
        before = self.stats.requeued
        for k in late:
            self._strike(self.leases[k].worker, now)
            self._drop_lease(k, requeue=True)
        return self.stats.requeued - before
