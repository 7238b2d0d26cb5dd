"""What comes back to a job (its WorkQueue's, queue.py): results, errors and second opinions,
the checks' verdicts on them applied (checks.py decides), liars quarantined and what they gave
computed again, and the coordinator's own evaluations.  It changes a batch only through the
batch's methods, the leases through the lease book (leases.py), an identity's record through
peers.py."""
from __future__ import annotations

import hmac
import logging
from collections import Counter

from common.ops import Limiter
from common.wire.envelope import Result

from .batch import COORDINATOR, Batch, Lease
from .checks import CRITICAL, Checks, critical_check, evaluate, judge, redo, settle
from .leases import Leases
from .peers import Peers
from .sizing import ItemSizer
from .view import QueueView

log = logging.getLogger("coordinator")

MAX_FAILURES = 3  # error reports for one range: the coordinator computes it itself
MAX_WORKER_ERRORS = 3  # errors from one worker without a success in between: that worker is bad, drop it
LIAR_EVERY_S = 1.0  # a quarantine is logged and written to the events at most this often (each names its count)


class Results:
    """The results path of the queue `view`, with its `checks`, `leases`, `peers` and `sizer`."""

    def __init__(self, view: QueueView, checks: Checks, leases: Leases, peers: Peers, sizer: ItemSizer, events):
        self.view, self.checks, self.leases, self.peers, self.sizer = view, checks, leases, peers, sizer
        self.events = events
        self.limit = Limiter(LIAR_EVERY_S)
        self.count: Counter = Counter()  # its share of QueueStats' fields
        self.now = 0.0  # the latest time it was told

    def credit(self, worker: str, res: Result, lease: Lease, now: float) -> None:
        """`worker` delivered `res` for `lease`: its record and the stream's unit time."""
        self.peers.delivered(worker)
        self.count["agent_steps"] += int(res.agent_steps)
        elapsed = min(float(res.elapsed_s), max(0.0, now - lease.issued))
        self.count["compute_s"] += elapsed
        self.sizer.measure(lease.batch.stream, elapsed, lease.count)

    def _lease_of(self, res: Result) -> Lease | None:
        """The lease `res` answers, if it carries that lease's token and its batch is open."""
        lease = self.leases.get(res.item)
        if lease is None or res.batch != lease.batch.id or lease.batch.id not in self.view.batches:
            self.count["ignored"] += 1
            return None
        if not hmac.compare_digest(lease.token, res.lease) or lease.worker in self.peers.liars:
            self.count["refused"] += 1
            return None
        return lease

    def result(self, res: Result, now: float) -> bool:
        """Store a result; False (not used) if it is unknown, stale, forged, a duplicate or invalid."""
        self.now = now
        self.peers.answered(res)
        late = self.leases.late(res.item)
        if late is not None:
            self._late(*late, res, now)
            return False
        lease = self._lease_of(res)
        if lease is None:
            return False
        b = lease.batch
        if lease.check:
            return self._opinion(lease, res, now)
        if b.done[lease.start:lease.start + lease.count].all():
            self.count["ignored"] += 1
            self.leases.remove(res.item)
            return False
        try:
            b.accept(lease.start, lease.count, res.body, int(res.agent_steps), int(res.simulated or res.agent_steps),
                     lease.worker)
        except ValueError:
            self.count["ignored"] += 1
            self.leases.drop(res.item, self.now)
            return False
        self.leases.remove(res.item)
        self.credit(lease.worker, res, lease, now)
        after = self.checks.after_accept(self.view, b, lease)
        for v in after.convert:  # a trusted copy still out becomes the second opinion
            self.leases.make_check(v)
        for v in after.take_back:
            self.leases.take_back(v.item)
        for v in after.outrun:  # its late result is compared with this one
            self.leases.outran(v, b.accepted[lease.start])
        if after.check:
            b.want(lease.start, lease.count, now, queued=not after.convert)
        return True

    def _late(self, lease: Lease, acc, res: Result, now: float) -> None:
        """A result for a copy that another worker's result outran.  Equal to the accepted one, it
        counts as delivered (else a far worker, whose every range a proven one copies and finishes
        first in short generations, would never be proven) and, from a trusted worker, confirms
        it; while its batch is open a different one is settled by the coordinator (issue 36: an
        honest worker's late copy catches a liar that outran it)."""
        if not hmac.compare_digest(lease.token, res.lease) or res.batch != lease.batch.id or lease.worker in self.peers.liars:
            self.count["refused"] += 1  # (kept: a forgery cannot take the holder's credit away)
            return
        self.leases.forget_late(res.item)
        b = lease.batch
        now_acc = b.accepted.get(lease.start)
        if acc.same_range(now_acc):  # the same acceptance, confirmed or corrected since
            acc = now_acc
        if b.evaluator is not None and b.id in self.view.batches and acc is now_acc:
            self._opinion(lease, res, now)
        elif bytes(res.body) == acc.body and int(res.agent_steps) == acc.agent_steps:
            self.credit(lease.worker, res, lease, now)
        else:
            self.count["ignored"] += 1

    def _opinion(self, lease: Lease, res: Result, now: float) -> bool:
        """Another result for an accepted range (a second opinion, or an outrun copy): judged by
        the checks."""
        b = lease.batch
        self.leases.remove(lease.item)
        acc = b.accepted.get(lease.start)
        if acc is None or acc.worker == lease.worker or (lease.check and lease.start not in b.checking):
            self.count["ignored"] += 1
            return False
        self.credit(lease.worker, res, lease, now)
        verdict = judge(self.view, acc, lease, bytes(res.body), int(res.agent_steps),
                        lambda: self._evaluate(b, lease.start, lease.count, "two workers' results differ"))
        self._apply(b, lease.start, verdict)
        return True

    def _apply(self, b: Batch, start: int, verdict) -> None:
        """Apply a Verdict of the checks on the accepted range of `b` at `start`."""
        self.count["mismatches"] += verdict.mismatch
        if verdict.correct is not None:
            if b.correct(start, *verdict.correct):
                self.leases.drop_range(b, start)
        if verdict.confirm is not None:
            self.count["confirmed"] += verdict.confirm != COORDINATOR
            self.peers.verify(b.accepted[start].worker)
            b.confirm(start, verdict.confirm)
            self.leases.drop_range(b, start)
        if verdict.verify is not None:
            self.peers.verify(verdict.verify)
        for worker, why in verdict.liars:
            self.quarantine(worker, why)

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
        errors = self.peers.error(lease.worker)
        if lease.check:  # no second opinion from it: someone else gives it
            self.leases.remove(lease.item)
            if lease.start in b.checking and not self.leases.holders(b, lease.start):
                b.want(lease.start, lease.count, self.now)
        else:
            failed = b.failed_on(lease.start, lease.worker)
            self.leases.drop(res.item, self.now)
            reports = len(failed) if b.evaluator is not None else len(set(failed))  # without an evaluator:
            # the old rule, different workers (identities cost nothing: never without one in this project)
            if reports >= MAX_FAILURES and b.error is None and not b.done[lease.start]:
                self._failing(b, lease.start, lease.count, list(failed), res.error)
        if errors >= MAX_WORKER_ERRORS:
            self.peers.drop(lease.worker)
            self.leases.drop_of(lease.worker, self.now)
        return True

    def _failing(self, b: Batch, start: int, count: int, reporters: list, error: str) -> None:
        """Workers reported MAX_FAILURES times that the range cannot be computed: the coordinator
        computes it (an error here gives the batch up) and quarantines the reporters."""
        units = f"units {start}..{start + count - 1}"
        if b.evaluator is None:
            b.give_up(f"{units} failed on workers {MAX_FAILURES} times; last error: {error}")
            return
        truth = self._evaluate(b, start, count, f"workers reported {len(reporters)} errors, the last: {error}")
        if truth is None:
            return
        try:
            b.solve(start, count, *truth)
        except ValueError as exc:
            b.give_up(f"{units}: the coordinator's own result is refused: {exc}")
            return
        self.leases.drop_range(b, start)
        for w in dict.fromkeys(reporters):
            self.quarantine(w, f"reported that {units} of batch {b.id} cannot be computed; the coordinator computed them")

    # ----------------------------------------------------------------- the coordinator's own evaluation
    def _evaluate(self, b: Batch, start: int, count: int, why: str) -> tuple[bytes, int] | None:
        """The range computed in process; None, with the batch given up, if it cannot be."""
        self.count["evaluated"] += 1
        truth, error = evaluate(b, start, count, why)
        if error is not None:
            b.give_up(error)
        return truth

    def settle(self, now: float) -> bool:
        """Finish the checks of every batch whose units are all in (Checks.due): second opinions
        the coordinator computes itself, then the critical units.  Whether it computed any (a
        batch may have finished: its owner should look at once)."""
        self.now = now
        did = False
        for what, b, start, count in self.checks.due(self.view, now):
            did = True
            if what == CRITICAL:
                self._critical(b)
            else:
                truth = self._evaluate(b, start, count, "a second opinion")
                if truth is not None:
                    self._apply(b, start, settle(b.accepted[start], truth,
                                                 f"units {start}..{start + count - 1} of batch {b.id}"))
            if b.error is not None:
                return did
        return did

    def _critical(self, b: Batch) -> None:
        """Confirm `b`'s critical units, all in one computation (the workers wait for it)."""
        evaluated, liar, error = critical_check(self.view, b)
        self.count["evaluated"] += evaluated
        if error is not None:
            b.give_up(error)
            return
        if liar is not None:
            self.count["mismatches"] += 1
            self.quarantine(*liar)
        b.critical_checked(liar is None)

    # ----------------------------------------------------------------- liars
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
        redone = 0
        for b, start, again in list(redo(self.view, worker)):
            if again:
                b.unaccept(start)
                self.count["requeued"] += 1
                self.leases.drop_range(b, start)
                redone += 1
            else:  # its word confirms nothing: ask someone else
                b.distrust(start)
                if start not in b.checking:
                    b.want(start, b.accepted[start].count, self.now)
        self.leases.drop_of(worker, self.now)
        if redone:
            self.events("recomputing", worker=worker, ranges=redone)
