"""A batch of work and its accepted results, a lease, and the in-process evaluator a client gives
its batches.  A Batch owns its state: the queue (queue.py) changes it only through the methods
below, each one step of the batch's life (a range handed out, requeued, accepted, confirmed,
corrected, taken back, given up).  No transport in here: the pool knows envelopes, not T-mazes."""
from __future__ import annotations

import bisect
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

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


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class Accepted:
    """The result a range was absorbed with, and who gave and confirmed it."""

    count: int
    body: bytes
    agent_steps: int
    worker: str
    confirmed: str | None = None  # the trusted worker that computed the same, or COORDINATOR

    def same_range(self, other: "Accepted | None") -> bool:
        """`other` is this acceptance of the range, confirmed or corrected since (a range is
        accepted again only once its worker is a liar, and a liar's results are refused)."""
        return other is not None and (other.count, other.worker) == (self.count, self.worker)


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
    The queue gives the batch its id (`open`)."""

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
        self.checks: list[tuple[int, int, float]] = []  # (start, count, since): second opinions waiting for a lease
        self.checking: set[int] = set()  # range starts whose second opinion is queued or out
        self.critical_ok = critical is None  # the critical units were confirmed by the coordinator
        self.unverified: dict[str, list[tuple[int, int]]] = {}  # set when it closes: the ranges of identities the
        # job did not start that no trusted computation confirmed, by identity (a client can audit them later)

    # ----------------------------------------------------------------- reading
    @property
    def finished(self) -> bool:
        return self.n_done == self.n and not self.checking and self.critical_ok

    @property
    def fresh(self) -> int:
        """Units not handed out yet: never handed out, or requeued."""
        return self.n - self.next_start + sum(c for _, c in self.retry)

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

    # ----------------------------------------------------------------- handing out
    def open(self, bid: int) -> None:
        """The queue opened it under id `bid`."""
        self.id = bid

    def take(self, count: int) -> int:
        """Hand out the next `count` units never handed out; returns the first."""
        start = self.next_start
        self.next_start += count
        self.items += 1
        return start

    def take_retry(self, count: int) -> int:
        """Hand out the first `count` units of the first requeued range (the rest waits); returns its start."""
        start, whole = self.retry.pop(0)
        if whole > count:
            self.retry.insert(0, (start + count, whole - count))
        self.items += 1
        return start

    def take_check(self, start: int) -> None:
        """The second opinion queued for `start` is leased."""
        self.checks = [c for c in self.checks if c[0] != start]
        self.items += 1

    def copied(self) -> None:
        """A copy of a range already out was leased."""
        self.items += 1

    def requeue(self, start: int, count: int) -> None:
        self.retry.append((start, count))
        self.requeued += 1

    def failed_on(self, start: int, worker: str) -> list:
        """`worker` reported that the range at `start` cannot be computed; every reporter so far."""
        self.failures.setdefault(start, []).append(worker)
        return self.failures[start]

    def give_up(self, error: str) -> None:
        if self.error is None:
            self.error = error

    # ----------------------------------------------------------------- results
    def accept(self, start: int, count: int, body: bytes, agent_steps: int, simulated: int, worker: str,
               confirmed: str | None = None) -> None:
        """Absorb a range's result (ValueError if `absorb` refuses it: nothing changes)."""
        self.absorb(start, count, body)
        self.done[start:start + count] = True
        self.n_done += count
        self.agent_steps += agent_steps
        self.simulated += simulated
        self.accepted[start] = Accepted(count, bytes(body), agent_steps, worker, confirmed)

    def solve(self, start: int, count: int, body: bytes, agent_steps: int) -> None:
        """The coordinator computed a range that kept failing on workers (ValueError as `accept`)."""
        self.accept(start, count, body, agent_steps, agent_steps, COORDINATOR, COORDINATOR)
        self.retry = [r for r in self.retry if r[0] != start]
        del self.failures[start]

    def unaccept(self, start: int) -> Accepted:
        """Forget a range's result (a liar's) and requeue it."""
        acc = self.accepted.pop(start)
        self.done[start:start + acc.count] = False
        self.n_done -= acc.count
        self.agent_steps -= acc.agent_steps
        self.critical_ok = self.critical is None
        self.checked(start)
        self.requeue(start, acc.count)
        return acc

    def confirm(self, start: int, by: str) -> None:
        """The job itself (trusted worker `by`, or COORDINATOR) computed the same as the accepted result."""
        self.accepted[start] = replace(self.accepted[start], confirmed=by)
        self.checked(start)

    def correct(self, start: int, body: bytes, agent_steps: int) -> bool:
        """Replace a range's result by the coordinator's own; False (the batch given up) if refused."""
        acc = self.accepted[start]
        try:
            self.absorb(start, acc.count, body)
        except ValueError as exc:
            self.give_up(f"units {start}..{start + acc.count - 1}: the coordinator's own result is refused: {exc}")
            return False
        self.agent_steps += agent_steps - acc.agent_steps
        self.accepted[start] = replace(acc, body=body, agent_steps=agent_steps, confirmed=COORDINATOR)
        self.checked(start)
        return True

    def distrust(self, start: int) -> None:
        """The range's confirmation came from a liar: it confirms nothing."""
        self.accepted[start] = replace(self.accepted[start], confirmed=None)

    def critical_checked(self, ok: bool) -> None:
        self.critical_ok = ok

    # ----------------------------------------------------------------- second opinions
    def want(self, start: int, count: int, since: float, queued: bool = True) -> None:
        """A second opinion on an accepted range is wanted: queued for a lease (unless one is out)."""
        self.checking.add(start)
        if queued and all(c[0] != start for c in self.checks):
            self.checks.append((start, count, since))

    def checked(self, start: int) -> None:
        """No second opinion on `start` is wanted any more."""
        self.checking.discard(start)
        self.checks = [c for c in self.checks if c[0] != start]

    def close(self, trusted) -> None:
        """Name in `unverified` the ranges that identities not in `trusted` gave and no trusted
        computation confirmed (what the coordinator computed is confirmed)."""
        for start, acc in sorted(self.accepted.items()):
            if acc.confirmed is None and acc.worker not in trusted:
                self.unverified.setdefault(acc.worker, []).append((start, acc.count))
