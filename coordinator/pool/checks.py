"""The queue's defence: which accepted results are computed again, and what a difference does.

Only the job itself confirms a result: a worker it started (`trusted`) or the coordinator's own
evaluation.  Two identities that agree prove nothing (identities cost nothing: one attacker may
hold thousands).  So every result of an identity on probation (fewer than `probation` of its
results verified so far) is computed again by the job before its batch closes: by a trusted
worker (a second opinion leased to it), or by the coordinator when none can give it in time.  Of
an identity past its probation a keyed-hash choice of `recheck` of its ranges is, and a batch's
critical units (a generation's elites) are computed by the coordinator once every unit is in;
what no trusted computation confirmed is named in the closed batch's `unverified`, so that its
client can audit it once an identity is found out (coordinator/ga/run.py goes back to the first
generation a liar changed).  Two results that differ are settled by the batch's in-process
evaluator; whoever was wrong is quarantined (no more items, results refused) and every result
of its that an open batch uses is computed again.  A range that keeps failing on workers is
computed by the coordinator, and the workers that reported it are quarantined.  The trusted
identities are never checked.  Evaluation is deterministic, so none of this changes a result.

The checks see the queue's scheduling through a narrow `LeaseBook` (queue.py implements it): the
open batches, the leases on a range, and what to do with a lease, a credit or a requeue.
"""
from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
from collections import OrderedDict
from typing import Protocol

from common.ops import Limiter
from common.wire.envelope import Result

from .batch import COORDINATOR, Accepted, Batch, ItemPolicy, Lease, QueueStats
from .peers import Peers

log = logging.getLogger("coordinator")

LIAR_EVERY_S = 1.0  # a quarantine is logged and written to the events at most this often (each names its count)
MAX_OUTRUN = 10_000  # outrun copies remembered (an unproven identity holds one item at a time)


class LeaseBook(Protocol):
    """What the checks need of the scheduling: the open batches, the time it was last told, the
    leases on a range, and three actions."""

    batches: dict[int, Batch]
    now: float

    def holders(self, b: Batch, start: int) -> list[Lease]: ...

    def remove(self, item: int) -> Lease | None: ...

    def take_back(self, item: int) -> Lease | None:
        """Remove a lease whose range another result finished (it may still count for its holder)."""

    def credit(self, worker: str, res: Result, lease: Lease, now: float) -> None:
        """`worker` delivered `res` for `lease`: its record and the stream's unit time."""

    def requeue(self, b: Batch, start: int, count: int) -> None:
        """Hand the range out again."""

    def drop_leases_of(self, worker: str) -> None:
        """Take back every lease of `worker`, requeued."""


class Checks:
    def __init__(self, book: LeaseBook, peers: Peers, policy: ItemPolicy, stats: QueueStats, events):
        self.book, self.peers, self.policy, self.stats, self.events = book, peers, policy, stats, events
        self.limit = Limiter(LIAR_EVERY_S)
        self._key = secrets.token_bytes(32)  # keys the choice of ranges to re-check (never seeded: it
        # changes no result, and no worker can tell which of its items will be checked)
        self.outrun: OrderedDict[int, tuple[Lease, Accepted]] = OrderedDict()  # item -> an unproven
        # identity's copy whose range another worker delivered first, and what was accepted for it

    def chosen(self, b: Batch, start: int, count: int) -> bool:
        """Whether the range is one of the `recheck` fraction computed twice: a keyed hash of its
        identity (batch, start, count), so the choice depends on no worker and no clock."""
        if self.policy.recheck <= 0:
            return False
        h = hmac.new(self._key, f"{b.id}:{start}:{count}".encode(), hashlib.sha256).digest()
        return int.from_bytes(h[:8], "little") < self.policy.recheck * 2.0 ** 64

    # ----------------------------------------------------------------- second opinions
    def accepted(self, b: Batch, lease: Lease, now: float) -> None:
        """The range of `lease` was just accepted.  If it is to be checked, a trusted worker's
        copy still out becomes its second opinion (else one is queued); other copies are
        pointless now (an unproven identity's late result may still prove it)."""
        trusted = self.peers.trusted
        wanted = b.evaluator is not None and lease.worker not in trusted and (
            not self.peers.earned(lease.worker) or self.chosen(b, lease.start, lease.count))
        checkers = 0
        for v in self.book.holders(b, lease.start):
            if wanted and v.worker in trusted:
                v.check = True
                checkers += 1
                continue
            self.book.take_back(v.item)
            if not self.peers.proven(v.worker):  # its late result may still prove it
                self.outrun[v.item] = (v, b.accepted[lease.start])
                while len(self.outrun) > MAX_OUTRUN:
                    self.outrun.popitem(last=False)
        if wanted:
            b.checking.add(lease.start)
            if not checkers:
                self.want(b, lease.start, lease.count, now)

    def late(self, res: Result, now: float) -> bool:
        """A result for an unproven identity's copy that another worker's result outran.  Equal to
        the accepted one, it counts as delivered (else a far worker, whose every range a proven
        one copies and finishes first in short generations, would never be proven); while its
        batch is open a different one is settled by the coordinator.  Returns False: the range
        was accepted already."""
        lease, acc = self.outrun[res.item]
        if not hmac.compare_digest(lease.token, res.lease) or res.batch != lease.batch.id or lease.worker in self.peers.liars:
            self.stats.refused += 1  # (kept: a forgery cannot take the holder's credit away)
            return False
        del self.outrun[res.item]
        b = lease.batch
        if b.evaluator is not None and b.id in self.book.batches and b.accepted.get(lease.start) is acc:
            self.opinion(lease, res, now)
        elif bytes(res.body) == acc.body and int(res.agent_steps) == acc.agent_steps:
            self.book.credit(lease.worker, res, lease, now)
        else:
            self.stats.ignored += 1
        return False

    def opinion(self, lease: Lease, res: Result, now: float) -> bool:
        """Another result for an accepted range: the same from a trusted worker confirms it (the
        same from another identity only counts as delivered); a different one is settled by the
        coordinator's own evaluation."""
        b = lease.batch
        self.book.remove(lease.item)
        acc = b.accepted.get(lease.start)
        if acc is None or acc.worker == lease.worker or (lease.check and lease.start not in b.checking):
            self.stats.ignored += 1
            return False
        self.book.credit(lease.worker, res, lease, now)
        if bytes(res.body) == acc.body and int(res.agent_steps) == acc.agent_steps:
            if lease.worker in self.peers.trusted:
                self._confirm(b, lease.start, acc, lease.worker)
            elif acc.worker in self.peers.trusted or acc.confirmed is not None:
                self.peers.verify(lease.worker)  # the same as the job's own result: it counts for its probation
            return True
        self.stats.mismatches += 1
        truth = self.evaluate(b, lease.start, lease.count, "two workers' results differ")
        if truth is None:
            return True
        body, agent_steps = truth
        units = f"units {lease.start}..{lease.start + lease.count - 1} of batch {b.id}"
        if (body, agent_steps) != (acc.body, acc.agent_steps):
            first = acc.worker
            self.correct(b, lease.start, body, agent_steps)
            self.quarantine(first, f"its result for {units} differs from the coordinator's")
        else:  # the first was true: the range is settled
            self._confirm(b, lease.start, acc, COORDINATOR)
        if (body, agent_steps) != (bytes(res.body), int(res.agent_steps)):
            self.quarantine(lease.worker, f"its second opinion on {units} differs from the coordinator's")
        return True

    def _confirm(self, b: Batch, start: int, acc: Accepted, by: str) -> None:
        """The job itself (trusted worker `by`, or COORDINATOR) computed the same as `acc`."""
        acc.confirmed = by
        self.stats.confirmed += by != COORDINATOR
        self.peers.verify(acc.worker)
        self.checked(b, start)

    def want(self, b: Batch, start: int, count: int, now: float | None = None) -> None:
        """Queue a second opinion on an accepted range."""
        b.checking.add(start)
        if all(c[0] != start for c in b.checks):
            b.checks.append([start, count, self.book.now if now is None else now])

    def wanted_of(self, worker: str, open_: list[Batch]):
        """A queued second opinion that `worker` may give (a trusted worker, not on its own
        result): (batch, start, count)."""
        if worker not in self.peers.trusted:
            return None
        for b in open_:
            for k, (start, count, _) in enumerate(b.checks):
                acc = b.accepted.get(start)
                if acc is None or start not in b.checking:
                    continue
                if acc.worker != worker and all(v.worker != worker for v in self.book.holders(b, start)):
                    del b.checks[k]
                    return b, start, count
        return None

    def checked(self, b: Batch, start: int) -> None:
        b.checking.discard(start)
        b.checks = [c for c in b.checks if c[0] != start]
        for v in self.book.holders(b, start):
            self.book.remove(v.item)

    # ----------------------------------------------------------------- the coordinator's own evaluation
    def evaluate(self, b: Batch, start: int, count: int, why: str) -> tuple[bytes, int] | None:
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

    def _self_check(self, b: Batch, start: int, count: int) -> None:
        """The second opinion on an accepted range, given by the coordinator itself."""
        truth = self.evaluate(b, start, count, "a second opinion")
        if truth is None:
            return
        acc = b.accepted[start]
        if truth != (acc.body, acc.agent_steps):
            self.stats.mismatches += 1
            worker = acc.worker
            self.correct(b, start, *truth)
            self.quarantine(worker, f"its result for units {start}..{start + count - 1} of batch {b.id} differs "
                                    f"from the coordinator's")
        else:
            self._confirm(b, start, acc, COORDINATOR)

    def correct(self, b: Batch, start: int, body: bytes, agent_steps: int) -> None:
        """Replace an accepted range's result by the coordinator's own."""
        acc = b.accepted[start]
        try:
            b.absorb(start, acc.count, body)
        except ValueError as exc:
            b.error = f"units {start}..{start + acc.count - 1}: the coordinator's own result is refused: {exc}"
            return
        b.agent_steps += agent_steps - acc.agent_steps
        acc.body, acc.agent_steps, acc.confirmed = body, agent_steps, COORDINATOR
        self.checked(b, start)

    def failed(self, b: Batch, start: int, count: int, reporters: list, error: str, max_failures: int) -> None:
        """Workers reported `max_failures` times that the range cannot be computed: the
        coordinator computes it (an error here gives the batch up) and quarantines the reporters."""
        if b.evaluator is None:
            b.error = (f"units {start}..{start + count - 1} failed on workers {max_failures} times; "
                       f"last error: {error}")
            return
        truth = self.evaluate(b, start, count, f"workers reported {len(reporters)} errors, the last: {error}")
        if truth is None:
            return
        body, agent_steps = truth
        try:
            b.absorb(start, count, body)
        except ValueError as exc:
            b.error = f"units {start}..{start + count - 1}: the coordinator's own result is refused: {exc}"
            return
        b.retry = [r for r in b.retry if r[0] != start]
        for v in self.book.holders(b, start):
            self.book.remove(v.item)
        b.done[start:start + count] = True
        b.n_done += count
        b.agent_steps += agent_steps
        b.simulated += agent_steps
        b.accepted[start] = Accepted(count, body, agent_steps, COORDINATOR, COORDINATOR)
        del b.failures[start]
        for w in dict.fromkeys(reporters):
            self.quarantine(w, f"reported that units {start}..{start + count - 1} of batch {b.id} cannot be "
                               f"computed; the coordinator computed them")

    # ----------------------------------------------------------------- quarantine
    def quarantine(self, worker: str, why: str) -> None:
        """`worker` gave a false result: it gets no more items, its results are refused, and every
        result of it that an open batch uses (not confirmed by the coordinator) is computed again.
        (Its results in closed batches are its client's to audit: Batch.unverified.)"""
        if not self.peers.quarantine(worker, why):
            return
        n = self.limit("liar")  # an attacker's identities cost nothing: its lines are bounded
        if n:
            more = f" ({n - 1} more quarantined since the last such line)" if n > 1 else ""
            log.error("worker %s is quarantined: %s%s", worker, why, more)
            self.events("liar", worker=worker, reason=why, count=n)
        redo = 0
        for b in self.book.batches.values():
            for start, acc in list(b.accepted.items()):
                if acc.worker == worker and acc.confirmed != COORDINATOR:
                    self._unaccept(b, start)
                    redo += 1
                elif acc.confirmed == worker:  # its word confirms nothing: ask someone else
                    acc.confirmed = None
                    if start not in b.checking:
                        self.want(b, start, acc.count)
        self.book.drop_leases_of(worker)
        if redo:
            self.events("recomputing", worker=worker, ranges=redo)

    def _unaccept(self, b: Batch, start: int) -> None:
        acc = b.accepted.pop(start)
        b.done[start:start + acc.count] = False
        b.n_done -= acc.count
        b.agent_steps -= acc.agent_steps
        b.critical_ok = b.critical is None
        self.checked(b, start)
        self.book.requeue(b, start, acc.count)

    # ----------------------------------------------------------------- a batch whose units are all in
    def settle(self, now: float) -> None:
        """Finish the checks of every batch whose units are all in: a second opinion that no
        trusted worker can give (none was seen lately) or took for `check_wait_s` is computed
        by the coordinator.  While units are still out and no trusted worker can give one, the
        coordinator computes one queued second opinion per call, beside the workers, so that
        few are left when the last unit comes in.  Then the critical units (a generation's
        elites): each one not in a confirmed range is computed by the coordinator and compared
        unit by unit; a difference quarantines the range's worker."""
        active = None
        early = 1  # second opinions computed here in this call while units are out
        for b in list(self.book.batches.values()):
            if b.error is not None:
                continue
            for start, count, since in list(b.checks):
                acc = b.accepted.get(start)
                if acc is None or start not in b.checking or self.book.holders(b, start):
                    continue
                if active is None:  # trusted workers that could still give a second opinion
                    active = self.peers.active(now)
                alone = not active - {acc.worker}
                if b.n_done < b.n:
                    if not alone or not early:
                        break
                    early -= 1
                elif not alone and now - since <= self.policy.check_wait_s:
                    continue
                self._self_check(b, start, count)
                if b.error is not None:
                    return
            if b.critical_ok or b.checking or b.n_done < b.n:
                continue
            if not self._critical(b):
                return

    def _critical(self, b: Batch) -> bool:
        """Confirm `b`'s critical units; False if they cannot be computed here (the batch is given up)."""
        todo = []  # (unit, its range's start, the result accepted for it): critical, not confirmed
        for u in sorted({int(u) for u in b.critical()}):
            start = b.range_of(u)
            acc = b.accepted[start]
            if acc.confirmed is None and acc.worker not in self.peers.trusted:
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
            return False
        for (u, _, acc), equal in zip(todo, same):
            if not equal:
                self.stats.mismatches += 1
                self.quarantine(acc.worker, f"its result for unit {u} of batch {b.id}, a critical one, differs "
                                            f"from the coordinator's")
                b.critical_ok = False
                return True
        b.critical_ok = True
        return True
