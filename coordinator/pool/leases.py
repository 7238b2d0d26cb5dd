"""The lease book of a job (its WorkQueue's, queue.py): every lease out, by item and by the range
it covers, what taking one back does (to its range, and to its holder's record in peers.py), and
the copies of unproven identities that another worker's result outran (their late results may
still prove them).  A lease is a value: one that becomes a second opinion is replaced."""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace
from typing import Iterator

from .batch import Accepted, Batch, Lease
from .peers import Peers

MAX_OUTRUN = 10_000  # outrun copies remembered (the oldest forgotten first)


class Leases:
    def __init__(self, peers: Peers):
        self.peers = peers
        self.requeued = 0  # ranges handed out again because their lease was dropped
        self.out: dict[int, Lease] = {}  # item -> its lease
        self.ranges: dict[tuple[int, int], set[int]] = {}  # (batch id, start) -> items leased on it
        self.outrun: OrderedDict[int, tuple[Lease, Accepted]] = OrderedDict()  # item -> an unproven identity's
        # copy whose range another worker delivered first, and what was accepted for it

    def add(self, lease: Lease) -> None:
        self.out[lease.item] = lease
        self.ranges.setdefault((lease.batch.id, lease.start), set()).add(lease.item)
        self.peers.hold(lease.worker, 1)

    def remove(self, item: int) -> Lease | None:
        lease = self.out.pop(item, None)
        if lease is None:
            return None
        key = (lease.batch.id, lease.start)
        held = self.ranges.get(key)
        if held is not None:
            held.discard(item)
            if not held:
                del self.ranges[key]
        self.peers.hold(lease.worker, -1)
        return lease

    def take_back(self, item: int) -> Lease | None:
        """Remove a lease whose range is done without its holder's result (if the holder never
        delivered, it still counts against it for a while: Peers.owe)."""
        lease = self.remove(item)
        if lease is not None:
            self.peers.owe(lease)
        return lease

    def drop_range(self, b: Batch, start: int) -> None:
        """Remove every lease on the range of `b` at `start` (it needs no more results)."""
        for v in self.holders(b, start):
            self.remove(v.item)

    def drop(self, item: int, now: float, requeue: bool = True) -> None:
        """Remove a lease whose result will not come; if `requeue` and no other lease is out on
        its range, the range is handed out again (a second opinion is wanted again)."""
        lease = self.remove(item)
        if lease is None or not requeue or self.holders(lease.batch, lease.start):
            return
        b = lease.batch
        if lease.check:
            if lease.start in b.checking:
                b.want(lease.start, lease.count, now)
        elif not b.done[lease.start]:
            b.requeue(lease.start, lease.count)
            self.requeued += 1

    def drop_of(self, worker: str, now: float) -> int:
        """Drop every lease `worker` holds, requeued; how many ranges were requeued."""
        before = self.requeued
        for k in [k for k, v in self.out.items() if v.worker == worker]:
            self.drop(k, now)
        return self.requeued - before

    def expire(self, now: float) -> int:
        """Drop the leases past their deadline, a strike against their holders; how many ranges
        were requeued."""
        late = [k for k, v in self.out.items() if v.deadline < now]
        self.peers.expire(now)
        before = self.requeued
        for k in late:
            self.peers.strike(self.out[k].worker, now)
            self.drop(k, now)
        return self.requeued - before

    def make_check(self, lease: Lease) -> None:
        """`lease`, out, is now a second opinion on its range."""
        self.out[lease.item] = replace(lease, check=True)

    def holders(self, b: Batch, start: int) -> list[Lease]:
        return [self.out[k] for k in self.ranges.get((b.id, start), ())]

    def holdings(self, batches: dict[int, Batch]) -> Iterator[tuple[Batch, int, list[Lease]]]:
        """Every range of the `batches` with leases out, with them."""
        for (bid, start), items in self.ranges.items():
            b = batches.get(bid)
            if b is not None:
                yield b, start, [self.out[k] for k in items]

    def items_of(self, batch: Batch) -> list[int]:
        """The items out on `batch`."""
        return [k for k, v in self.out.items() if v.batch is batch]

    def outran(self, lease: Lease, acc: Accepted) -> None:
        """Remember an unproven identity's copy of a range accepted as `acc` from another."""
        self.outrun[lease.item] = (lease, acc)
        while len(self.outrun) > MAX_OUTRUN:
            self.outrun.popitem(last=False)

    def late(self, item: int) -> tuple[Lease, Accepted] | None:
        """The outrun copy `item` names (not out any more), if remembered."""
        return self.outrun.get(item) if item not in self.out else None

    def forget_late(self, item: int) -> None:
        del self.outrun[item]

    def __len__(self) -> int:
        return len(self.out)

    def __contains__(self, item: int) -> bool:
        return item in self.out

    def __iter__(self):
        return iter(self.out)

    def get(self, item: int) -> Lease | None:
        return self.out.get(item)

    def __getitem__(self, item: int) -> Lease:
        return self.out[item]

    def values(self):
        return self.out.values()

    def items(self):
        return self.out.items()
