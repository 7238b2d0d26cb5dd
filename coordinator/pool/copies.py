"""Which leased range a worker copies when it gets no range of its own (the queue asks, queue.py).

Two kinds of copy.  A newcomer's `shadow`: an identity that has delivered nothing copies a range
a trusted or proven worker holds, so that nobody waits for it (and a trusted worker's equal
result counts for its probation).  A `backup`, when nothing is left to hand out but leased
ranges: a range that only identities that never delivered hold, for any worker (a hoarder cannot
hold a batch back), or a straggler's, for a worker that has delivered.  The first result of a
range wins; the queue takes the other copies back.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from .batch import Lease

if TYPE_CHECKING:
    from .queue import WorkQueue


def shadow(q: "WorkQueue", worker: str) -> Lease | None:
    """A lease to copy for `worker`, an identity that has delivered nothing: the newest range
    a trusted worker holds (an equal result then counts as verified), else one a worker that
    has delivered holds.  Its copy delays nothing: the range's holder delivers it anyway.
    None when no such worker holds a range (the run's first second: then it takes a
    small range of its own)."""
    best, best_key = None, None
    for (bid, start), items in q.ranges.items():
        b = q.batches.get(bid)
        if b is None or b.error is not None or b.done[start]:
            continue
        holders = [q.leases[k] for k in items]
        if any(v.worker == worker or v.check for v in holders):
            continue
        for v in holders:
            trusted = v.worker in q.peers.trusted
            if q.peers.proven(v.worker):
                key = (trusted, v.issued)
                if best_key is None or key > best_key:
                    best, best_key = v, key
    return best


def backup(q: "WorkQueue", now: float, worker: str, new: bool = False) -> Lease | None:
    """A lease to copy for `worker` when nothing else is left: first a range that only
    identities that have delivered nothing hold (a hoarder cannot hold a batch back), the one
    with the fewest copies and the oldest of those; then, for a worker that has delivered
    (not `new`), the oldest out far longer than usual (a straggler).  The copies of identities
    that delivered nothing are not counted against `max_copies`, and a newcomer's are not
    limited: identities cost nothing, so hoarders could otherwise fill every copy of every
    range in a run's first second, before anyone has delivered, and leave honest newcomers
    nothing to prove themselves with."""
    p = q.policy
    urgent = late = urgent_key = None
    for (bid, start), items in q.ranges.items():
        b = q.batches.get(bid)
        if b is None or b.error is not None or not items:
            continue
        holders = [q.leases[k] for k in items]
        first = min(holders, key=lambda v: v.issued)
        if first.check:  # a copy of a second opinion is one too: a trusted worker's only
            acc = b.accepted.get(start)
            if start not in b.checking or acc is None or acc.worker == worker or worker not in q.peers.trusted:
                continue
        elif b.done[start]:
            continue
        if any(v.worker == worker for v in holders):
            continue
        vouched = sum(q.peers.proven(v.worker) for v in holders)
        if not vouched:
            key = (len(holders), first.issued)
            if urgent_key is None or key < urgent_key:
                urgent, urgent_key = first, key
        elif not new and vouched < p.max_copies:
            wait = max(p.straggler_min_s, p.straggler_factor * q.sizer.expected_s(b, first.count))
            if now - first.issued > wait and (late is None or first.issued < late.issued):
                late = first
    return urgent or late
