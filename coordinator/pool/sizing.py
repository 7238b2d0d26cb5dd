"""How many units an item holds (the queue asks, queue.py): about `target_s` of work at the unit
time measured on its batch's stream, the end of the work split finely (guided self-scheduling:
never more than remaining / (2 x workers)), and little for an identity that has delivered nothing.
The unit times measured are this module's own state; nothing here changes a result."""
from __future__ import annotations

import math
from typing import Callable

from .batch import Batch
from .policy import ItemPolicy


class ItemSizer:
    """Item sizes for `policy`, with `pool_size()` the workers items are cut for."""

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
