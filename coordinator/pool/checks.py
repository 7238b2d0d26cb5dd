"""The queue's defence: which accepted results are computed again, and what a difference does.
A policy: it reads the queue's view (view.py) and returns decisions; the queue applies them.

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
"""
from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from typing import Iterator

from .batch import COORDINATOR, Accepted, Batch, Lease
from .policy import ItemPolicy
from .view import QueueView

SELF_CHECK, CRITICAL = "self-check", "critical"  # what `Checks.due` asks the coordinator to compute


@dataclass(frozen=True)
class AfterAccept:
    """What follows the acceptance of a range: whether it is to be checked, the trusted copies
    still out that become its second opinion, and the other copies to take back (`outrun`: all
    of them, remembered: a late result that is the same proves an unproven identity, or confirms
    the range when a trusted worker sent it; one that differs is settled, a detection for free)."""

    check: bool
    convert: tuple[Lease, ...] = ()
    take_back: tuple[Lease, ...] = ()
    outrun: tuple[Lease, ...] = ()


@dataclass(frozen=True)
class Verdict:
    """What a comparison of results for one accepted range decided."""

    confirm: str | None = None  # the accepted result is confirmed by this (a trusted worker, or COORDINATOR)
    verify: str | None = None  # an identity whose result was the same as the job's own (its probation)
    correct: tuple[bytes, int] | None = None  # the coordinator's result, replacing the accepted one
    liars: tuple[tuple[str, str], ...] = ()  # (identity, why) to quarantine
    mismatch: bool = False  # two results differed


class Checks:
    """The defence of a job with `policy` (its key chooses the ranges re-checked)."""

    def __init__(self, policy: ItemPolicy):
        self.policy = policy
        self._key = secrets.token_bytes(32)  # keys the choice of ranges to re-check (never seeded: it
        # changes no result, and no worker can tell which of its items will be checked)

    def chosen(self, b: Batch, start: int, count: int) -> bool:
        """Whether the range is one of the `recheck` fraction computed twice: a keyed hash of its
        identity (batch, start, count), so the choice depends on no worker and no clock."""
        if self.policy.recheck <= 0:
            return False
        h = hmac.new(self._key, f"{b.id}:{start}:{count}".encode(), hashlib.sha256).digest()
        return int.from_bytes(h[:8], "little") < self.policy.recheck * 2.0 ** 64

    def after_accept(self, view: QueueView, b: Batch, lease: Lease) -> AfterAccept:
        """The range of `lease` was just accepted.  If it is to be checked, a trusted worker's
        copy still out becomes its second opinion (else one is queued); the other copies are
        taken back, and their late results compared with the accepted one (AfterAccept)."""
        peers = view.peers
        wanted = b.evaluator is not None and lease.worker not in peers.trusted and (
            not peers.earned(lease.worker) or self.chosen(b, lease.start, lease.count))
        others = view.holders(b, lease.start)
        convert = tuple(v for v in others if wanted and v.worker in peers.trusted)
        back = tuple(v for v in others if v not in convert)
        return AfterAccept(wanted, convert, back, back)

    def due(self, view: QueueView, now: float) -> Iterator[tuple[str, Batch, int, int]]:
        """What the coordinator computes now, one at a time (each is applied before the next is
        chosen): (SELF_CHECK, batch, start, count), a second opinion no trusted worker can give
        (none was seen lately) or took for `check_wait_s`, in a batch whose units are all in;
        while units are still out and no trusted worker can give one, one queued second opinion
        per call, beside the workers, so that few are left when the last unit comes in.  Then
        (CRITICAL, batch, 0, 0): its critical units (a generation's elites) are to be confirmed."""
        active = None
        early = 1  # second opinions computed here in this call while units are out
        for b in list(view.batches.values()):
            if b.error is not None:
                continue
            for start, count, since in list(b.checks):
                acc = b.accepted.get(start)
                if acc is None or start not in b.checking or view.holders(b, start):
                    continue
                if active is None:  # trusted workers that could still give a second opinion
                    active = view.peers.active(now)
                alone = not active - {acc.worker}
                if b.n_done < b.n:
                    if not alone or not early:
                        break
                    early -= 1
                elif not alone and now - since <= self.policy.check_wait_s:
                    continue
                yield SELF_CHECK, b, start, count
            if not (b.critical_ok or b.checking or b.n_done < b.n):
                yield CRITICAL, b, 0, 0


def judge(view: QueueView, acc: Accepted, lease: Lease, body: bytes, agent_steps: int, truth) -> Verdict:
    """Another result (`body`, `agent_steps` of `lease`'s holder) for a range accepted as
    `acc`: the same from a trusted worker confirms it (the same as the job's own counts for
    the other's probation); a different one is settled by `truth()`, the coordinator's own
    (None: it cannot be computed, the batch is given up)."""
    trusted = view.peers.trusted
    if (body, agent_steps) == (acc.body, acc.agent_steps):
        if lease.worker in trusted:
            return Verdict(confirm=lease.worker)
        if acc.worker in trusted or acc.confirmed is not None:
            return Verdict(verify=lease.worker)
        return Verdict()
    got = truth()
    if got is None:
        return Verdict(mismatch=True)
    units = f"units {lease.start}..{lease.start + lease.count - 1} of batch {lease.batch.id}"
    verdict = settle(acc, got, units)
    liars = verdict.liars
    if got != (body, agent_steps):
        liars += ((lease.worker, f"its second opinion on {units} differs from the coordinator's"),)
    return Verdict(verdict.confirm, None, verdict.correct, liars, True)


def settle(acc: Accepted, truth: tuple[bytes, int], units: str) -> Verdict:
    """The coordinator computed `truth` for a range accepted as `acc`."""
    if truth == (acc.body, acc.agent_steps):
        return Verdict(confirm=COORDINATOR)
    return Verdict(correct=truth, liars=((acc.worker, f"its result for {units} differs from the coordinator's"),),
                   mismatch=True)


def second_opinion_for(view: QueueView, worker: str, open_: list[Batch]) -> tuple[Batch, int, int] | None:
    """A queued second opinion that `worker` may give (a trusted worker, not on its own
    result): (batch, start, count)."""
    if worker not in view.peers.trusted:
        return None
    for b in open_:
        for start, count, _ in b.checks:
            acc = b.accepted.get(start)
            if acc is None or start not in b.checking:
                continue
            if acc.worker != worker and all(v.worker != worker for v in view.holders(b, start)):
                return b, start, count
    return None


def evaluate(b: Batch, start: int, count: int, why: str) -> tuple[tuple[bytes, int] | None, str | None]:
    """The range computed in process by the batch's evaluator: (result, None), or (None, why not)."""
    try:
        body, agent_steps = b.evaluator.compute(b.kind, b.body(start, count), b.fetch)
    except Exception as exc:
        return None, (f"units {start}..{start + count - 1} cannot be computed by the coordinator either "
                      f"({why}): {type(exc).__name__}: {exc}")
    return (bytes(body), int(agent_steps)), None


def critical_check(view: QueueView, b: Batch) -> tuple[int, tuple[str, str] | None, str | None]:
    """`b`'s critical units whose ranges no trusted computation confirmed, computed in process
    and compared unit by unit: (units computed, the first identity whose result differs with
    why or None, why they cannot be computed or None)."""
    todo = []  # (unit, its range's start, the result accepted for it)
    for u in sorted({int(u) for u in b.critical()}):
        start = b.range_of(u)
        acc = b.accepted[start]
        if acc.confirmed is None and acc.worker not in view.peers.trusted:
            todo.append((u, start, acc))
    try:
        mine = b.evaluator.compute_units(b.kind, [b.body(u, 1) for u, _, _ in todo], b.fetch) if todo else []
        if len(mine) != len(todo):
            raise ValueError(f"{len(mine)} results for {len(todo)} units")
        for (u, start, acc), one in zip(todo, mine):
            if b.evaluator.units(b.kind, one)[0] != b.evaluator.units(b.kind, acc.body)[u - start]:
                why = f"its result for unit {u} of batch {b.id}, a critical one, differs from the coordinator's"
                return len(todo), (acc.worker, why), None
    except Exception as exc:
        units = ", ".join(str(u) for u, _, _ in todo)
        return len(todo), None, f"units {units} cannot be computed by the coordinator: {type(exc).__name__}: {exc}"
    return len(todo), None, None


def redo(view: QueueView, worker: str) -> Iterator[tuple[Batch, int, bool]]:
    """What a quarantine of `worker` undoes in the open batches: (batch, start, True) for each
    result of its not confirmed by the coordinator (computed again), (batch, start, False) for
    each range its word confirmed (it confirms nothing: someone else is asked)."""
    for b in list(view.batches.values()):
        for start, acc in list(b.accepted.items()):
            if acc.worker == worker and acc.confirmed != COORDINATOR:
                yield b, start, True
            elif acc.confirmed == worker:
                yield b, start, False
