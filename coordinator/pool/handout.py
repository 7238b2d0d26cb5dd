"""Which range a worker gets when it asks (the queue asks and applies the answer, queue.py): the
scheduling policy, newcomers' included.  Pure functions of a read-only view (view.py).

In order: an identity that has delivered nothing copies a range a trusted or proven worker holds
(`shadow`: nobody waits for it, and a trusted worker's equal result counts for its probation);
else a requeued range (a newcomer only its head); else, for a trusted worker, a second opinion
the checks want (checks.py); else fresh units, sized by sizing.py (small for a newcomer); else,
when nothing is left but leased ranges, a `backup` copy: of a range only identities that never
delivered hold (a hoarder cannot hold a batch back), or of a straggler's.  The first result of a
range wins; the queue takes the other copies back.  What an identity may hold at all is
peers.py's (`Peers.allowance`).
"""
from __future__ import annotations

from dataclasses import dataclass

from .batch import Batch, Lease
from .checks import second_opinion_for
from .sizing import ItemSizer
from .view import QueueView

COPY, RETRY, CHECK, FRESH = "copy", "retry", "check", "fresh"  # how a range was chosen


@dataclass(frozen=True)
class Choice:
    """The range to lease to a worker, and how it was chosen (COPY: another lease's range)."""

    batch: Batch
    start: int
    count: int
    how: str
    check: bool = False  # a second opinion (or a copy of one)


def choose(view: QueueView, sizer: ItemSizer, worker: str, now: float) -> Choice | None:
    """The range `worker` gets now, or None when there is nothing for it (the caller checked that
    it may hold one more)."""
    open_ = view.open_batches()
    if not open_:
        return None
    new = not view.peers.proven(worker)  # what it may take is bounded
    if new:  # while trusted or proven workers hold ranges, a newcomer only copies one: nobody waits for it
        lease = shadow(view, worker)
        if lease is not None:
            return Choice(lease.batch, lease.start, lease.count, COPY)
    b = next((b for b in open_ if b.retry), None)
    if b is not None:
        start, count = b.retry[0]
        if new:  # a newcomer takes the head of a requeued range; the rest waits for the next
            count = min(count, sizer.new_cap(sum(x.fresh for x in open_)))
        return Choice(b, start, count, RETRY)
    got = second_opinion_for(view, worker, open_)  # (trusted workers only)
    if got is not None:
        return Choice(*got, CHECK, check=True)
    b = next((b for b in open_ if b.next_start < b.n), None)
    if b is not None:
        count = sizer.units(b, sum(x.n - x.next_start for x in open_), new)
        return Choice(b, b.next_start, count, FRESH)
    lease = backup(view, now, worker, new)
    if lease is not None:
        return Choice(lease.batch, lease.start, lease.count, COPY, check=lease.check)
    return None


def shadow(view: QueueView, worker: str) -> Lease | None:
    """A lease to copy for `worker`, an identity that has delivered nothing: the newest range
    a trusted worker holds (an equal result then counts as verified), else one a worker that
    has delivered holds.  Its copy delays nothing: the range's holder delivers it anyway.
    None when no such worker holds a range (the run's first second: then it takes a
    small range of its own)."""
    peers = view.peers
    best, best_key = None, None
    for b, start, holders in view.holdings():
        if b.error is not None or b.done[start]:
            continue
        if any(v.worker == worker or v.check for v in holders):
            continue
        for v in holders:
            if peers.proven(v.worker):
                key = (v.worker in peers.trusted, v.issued)
                if best_key is None or key > best_key:
                    best, best_key = v, key
    return best


def backup(view: QueueView, now: float, worker: str, new: bool = False) -> Lease | None:
    """A lease to copy for `worker` when nothing else is left: first a range that only
    identities that have delivered nothing hold (a hoarder cannot hold a batch back), the one
    with the fewest copies and the oldest of those; then, for a worker that has delivered
    (not `new`), the oldest out far longer than usual (a straggler).  The copies of identities
    that delivered nothing are not counted against `max_copies`, and a newcomer's are not
    limited: identities cost nothing, so hoarders could otherwise fill every copy of every
    range in a run's first second, before anyone has delivered, and leave honest newcomers
    nothing to prove themselves with."""
    p, peers = view.policy, view.peers
    urgent = late = urgent_key = None
    for b, start, holders in view.holdings():
        if b.error is not None or not holders:
            continue
        first = min(holders, key=lambda v: v.issued)
        if first.check:  # a copy of a second opinion is one too: a trusted worker's only
            acc = b.accepted.get(start)
            if start not in b.checking or acc is None or acc.worker == worker or worker not in peers.trusted:
                continue
        elif b.done[start]:
            continue
        if any(v.worker == worker for v in holders):
            continue
        vouched = sum(peers.proven(v.worker) for v in holders)
        if not vouched:
            key = (len(holders), first.issued)
            if urgent_key is None or key < urgent_key:
                urgent, urgent_key = first, key
        elif not new and vouched < p.max_copies:
            wait = max(p.straggler_min_s, p.straggler_factor * view.expected_s(b, first.count))
            if now - first.issued > wait and (late is None or first.issued < late.issued):
                late = first
    return urgent or late
