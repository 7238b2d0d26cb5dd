"""What each worker has done for a job, and the job's status built from it (`coordinator status`).

Memory stays flat however long the job: recent results are kept for the last minute only (the
rates), and at most MAX_WORKERS workers (the one silent longest is forgotten).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

from common.wire.status import MAX_WORKERS, JobStatus, WorkerStatus

RATE_WINDOW_S = 60.0  # agent-steps per second are measured over the last minute


@dataclass
class WorkerTally:
    """What one worker has done for this job."""

    items: int = 0
    agent_steps: int = 0
    errors: int = 0
    last_seen: float = 0.0
    recent: deque = field(default_factory=deque)  # (time, agent-steps) of recent results

    def seen(self, now: float) -> None:
        self.last_seen = now

    def delivered(self, agent_steps: int, now: float) -> None:
        """A result of it was accepted."""
        self.items += 1
        self.agent_steps += agent_steps
        self.recent.append((now, agent_steps))
        _prune(self.recent, now)

    def errored(self) -> None:
        self.errors += 1


def _prune(recent: deque, now: float) -> None:
    while recent and recent[0][0] < now - RATE_WINDOW_S:
        recent.popleft()


def _rate(recent: deque, now: float, since: float) -> float:
    _prune(recent, now)
    span = min(RATE_WINDOW_S, max(1e-9, now - since))
    return sum(w for _, w in recent) / span


class Tally:
    def __init__(self, started: float):
        self.started = started
        self.workers: dict[str, WorkerTally] = {}  # every worker that asked for work
        self.recent: deque = deque()  # (time, agent-steps) of recent accepted results
        self.items_done = 0

    def worker(self, name: str, now: float) -> WorkerTally:
        """`name`'s tally, seen now."""
        w = self.workers.get(name)
        if w is None:
            if len(self.workers) >= MAX_WORKERS:  # forget the one silent longest
                del self.workers[min(self.workers, key=lambda k: self.workers[k].last_seen)]
            w = self.workers[name] = WorkerTally()
        w.seen(now)
        return w

    def seen(self, name: str, now: float) -> None:
        """A request of `name` came: its tally's last-seen time, if it has a tally."""
        w = self.workers.get(name)
        if w is not None:
            w.seen(now)

    def forget(self, name: str) -> None:
        self.workers.pop(name, None)

    def delivered(self, w: WorkerTally, agent_steps: int, now: float) -> None:
        """A result of `w` was accepted."""
        w.delivered(agent_steps, now)
        self.recent.append((now, agent_steps))
        _prune(self.recent, now)
        self.items_done += 1

    def computed(self) -> int:
        """How many workers had results accepted."""
        return sum(1 for w in self.workers.values() if w.items)

    def status(self, job: str, d: dict, queue, identities: int) -> JobStatus:
        """The job's status: `d` the client's description (kind, name, seed, done, total, unit,
        eta_s), `queue` its WorkQueue, `identities` how many it knows."""
        now = time.monotonic()
        leases: dict[str, int] = {}
        for lease in queue.leases.values():
            leases[lease.worker] = leases.get(lease.worker, 0) + 1
        queued = sum(b.n - b.next_start + sum(c for _, c in b.retry) for b in queue.batches.values())
        rows = [WorkerStatus(wid, wid.rsplit("-", 2)[0] if wid.count("-") >= 2 else "", w.items, w.agent_steps,
                             round(_rate(w.recent, now, self.started), 1), round(now - w.last_seen, 2), w.errors,
                             leases.get(wid, 0))
                for wid, w in sorted(self.workers.items()) if w.items]  # only workers that delivered
        others = max(0, identities - len(rows))  # the identities that have not delivered: a count
        return JobStatus(job, d["kind"], str(d["name"])[:200], d["seed"], int(d["done"]), int(d["total"]),
                         d["unit"], self.items_done, len(queue.leases), int(queued), queue.stats.requeued,
                         round(_rate(self.recent, now, self.started), 1), d["eta_s"], round(now - self.started, 2),
                         rows, others)
