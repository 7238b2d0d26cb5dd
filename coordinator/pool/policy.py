"""The constants of a job's scheduling and defence: the item time, the lease times, the copies,
what an identity may hold and how its results are checked (`ItemPolicy.of` a job's pool
settings).  Which module applies each: sizing.py (item sizes), handout.py (which range to whom),
peers.py (what an identity may hold), checks.py (which results are computed again)."""
from __future__ import annotations

from dataclasses import dataclass

from .settings import ITEMS_PER_S, PoolSettings


@dataclass(frozen=True)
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
