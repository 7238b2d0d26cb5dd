"""What a job knows of each identity that asks it for work, and what that lets it hold.

An identity is one the job gave out (coordinator/pool/server.py).  A new one may hold one item at
a time; one that has delivered `max_held`; every lease of it that expires costs one, and once
none is left it is suspended for a while (doubling).  The identities the job started itself are
`trusted` (their results are never checked).  Any other identity is on probation until
`probation` of its results were `verified` (computed the same by the job itself: a trusted worker
or the coordinator); then it has `earned` trust, and only a share of its results is checked.  A
`liar` (quarantined: it gave a false result) and a `dropped` one (its items kept failing) get
nothing more.
"""
from __future__ import annotations

import hmac
import math
from dataclasses import dataclass, replace

from .batch import Lease
from .policy import ItemPolicy


@dataclass(frozen=True)
class Peer:
    """What the queue knows of one identity (a value: Peers replaces it)."""

    delivered: int = 0  # results accepted
    verified: int = 0  # of them, computed the same by the job itself (a trusted worker or the coordinator)
    errors: int = 0  # errors since its last accepted result
    strikes: int = 0  # leases that expired since its last accepted result
    suspended_until: float = 0.0
    held: int = 0  # leases out now
    owed: int = 0  # leases taken back unanswered that still count against it (Peers.owe)
    last_seen: float = -math.inf


class Peers:
    """Every identity's record (`of`), the standing each has (trusted, liar, dropped), and the
    identities that delivered (`delivering`: they size the items).  The one writer of them all."""

    def __init__(self, policy: ItemPolicy):
        self.policy = policy
        self.records: dict[str, Peer] = {}
        self.delivering: set[str] = set()
        self.dropped: set[str] = set()  # workers whose items failed repeatedly: they get no more
        self.liars: dict[str, str] = {}  # quarantined workers -> why
        self.trusted: set[str] = set()  # workers this job started itself: none of their results is checked
        self.owed: dict[int, Lease] = {}  # item -> a lease of an identity that never delivered, taken back unanswered

    def of(self, worker: str) -> Peer:
        p = self.records.get(worker)
        if p is None:
            p = self.records[worker] = Peer()
        return p

    def _set(self, worker: str, **changes) -> Peer:
        p = self.records[worker] = replace(self.of(worker), **changes)
        return p

    def seen(self, worker: str, now: float) -> Peer:
        """`worker` asked for work now; its record."""
        return self._set(worker, last_seen=now)

    def hold(self, worker: str, n: int) -> None:
        """`worker` holds `n` more leases (fewer, if negative)."""
        if n > 0 or worker in self.records:
            self._set(worker, held=max(0, self.of(worker).held + n))

    def error(self, worker: str) -> int:
        """`worker` reported an error; how many since its last accepted result."""
        return self._set(worker, errors=self.of(worker).errors + 1).errors

    def forget(self, worker: str) -> None:
        """Drop what is known of an identity that holds nothing (the server's table is bounded)."""
        p = self.records.get(worker)
        if p is not None and not p.held and not p.owed and worker not in self.liars:
            del self.records[worker]
            self.delivering.discard(worker)

    def allowance(self, worker: str, now: float) -> int:
        """How many items `worker` may hold now: one for a new identity, `max_held` for one that
        has delivered, one less for every lease of it that expired since its last result, and
        none while it is suspended."""
        p = self.of(worker)
        if worker in self.liars or worker in self.dropped or now < p.suspended_until:
            return 0
        base = 1 if p.delivered == 0 else self.policy.max_held
        return max(1, base - p.strikes)

    def owe(self, lease: Lease) -> None:
        """`lease` was taken back without its holder's result (another finished its range, or its
        batch closed).  If the holder never delivered, the lease still counts against what it
        may hold until its result comes or its deadline passes (a strike then, as for any lease
        that expires): an identity that takes items and never answers holds one item per lease
        time, not one per batch."""
        if not self.proven(lease.worker):
            self.owed[lease.item] = lease
            self._set(lease.worker, owed=self.of(lease.worker).owed + 1)

    def answered(self, res) -> None:
        """A result or an error came: if it is for an owed lease, with its token, that no longer counts."""
        lease = self.owed.get(res.item)
        if lease is not None and hmac.compare_digest(lease.token, res.lease):
            self._release(res.item)

    def expire(self, now: float) -> None:
        """Owed leases past their deadline: a strike against their holders."""
        for k in [k for k, v in self.owed.items() if v.deadline < now]:
            self.strike(self._release(k).worker, now)

    def _release(self, item: int) -> Lease:
        lease = self.owed.pop(item)
        p = self.records.get(lease.worker)
        if p is not None:
            self._set(lease.worker, owed=max(0, p.owed - 1))
        return lease

    def strike(self, worker: str, now: float) -> None:
        """A lease of `worker` expired."""
        p = self._set(worker, strikes=self.of(worker).strikes + 1)
        base = 1 if p.delivered == 0 else self.policy.max_held
        if p.strikes >= base:
            self._set(worker, suspended_until=now + min(3600.0, self.policy.suspend_s * 2 ** (p.strikes - base)))

    def delivered(self, worker: str) -> None:
        """A result of `worker` was accepted."""
        self._set(worker, delivered=self.of(worker).delivered + 1, errors=0, strikes=0)
        self.delivering.add(worker)

    def working(self) -> int:
        """How many identities have delivered, or are trusted (they will)."""
        return len(self.delivering) + sum(1 for w in self.trusted if w not in self.delivering)

    def proven(self, worker: str) -> bool:
        """Trusted, or it has delivered a result."""
        return worker in self.trusted or self.of(worker).delivered > 0

    def verify(self, worker: str) -> None:
        """A result of `worker` was computed the same by the job itself."""
        self._set(worker, verified=self.of(worker).verified + 1)

    def earned(self, worker: str) -> bool:
        """Whether `worker` is past its probation: trusted, or `probation` of its results verified."""
        return worker in self.trusted or self.of(worker).verified >= self.policy.probation

    def trust(self, worker: str) -> None:
        """`worker` is one the job started itself: none of its results is checked."""
        self.trusted.add(worker)

    def drop(self, worker: str) -> None:
        """`worker`'s items kept failing: it gets no more."""
        self.dropped.add(worker)
        self.gone(worker)

    def gone(self, worker: str) -> None:
        """`worker`'s liveliness token went away: it no longer sizes the items."""
        self.delivering.discard(worker)

    def quarantine(self, worker: str, why: str) -> bool:
        """Mark `worker` a liar; False if it was one already."""
        if worker in self.liars:
            return False
        self.liars[worker] = why
        self.delivering.discard(worker)
        return True

    def active(self, now: float) -> set[str]:
        """The trusted workers that could still give a second opinion: seen lately, in good standing."""
        return {w for w in self.trusted if w in self.records and now - self.records[w].last_seen < self.policy.active_s
                and w not in self.liars and w not in self.dropped}
