"""The one way a client sends work to the pool: a batch of units (a generation's genomes, a
sweep's episodes) submitted, its results gathered in unit order, with progress.

A client describes its batch as a `Work`: the payload kind, the number of units, the item body
of any range and how a result body reads as rows (the T-maze kinds, `GAWork` and
`EpisodeWork`, live beside their payloads in common/wire/tmaze.py).  `PoolClient.submit` makes
the queue's Batch of it and returns a `Submission` whose `results` fill as items come in;
a fourth kind of work is one more `Work`.  Without a server the same items are computed here, by
the evaluator the batches are given (the worker's own compute function).
"""
from __future__ import annotations

from typing import Callable, Protocol, Sequence

import numpy as np

from .batch import Batch, Evaluator

LOCAL_UNITS = 50_000  # units per item computed in process: far inside the message bounds (an episode ~110 bytes)


class Work(Protocol):
    """A batch's payload cut by range: `body(start, count)` is the payload of an item,
    `blank()` the results before any is in and `read(result body)` those of one item, as named
    arrays of one row per unit; `blobs` (digest -> bytes) are what its items name instead of
    carrying; an item holds at most `max_units` units."""

    kind: str
    n: int
    max_units: int
    blobs: dict

    def body(self, start: int, count: int) -> bytes: ...

    def blank(self) -> dict[str, np.ndarray]: ...

    def read(self, data: bytes) -> dict[str, np.ndarray]: ...


class Submission:
    """One batch of work on the pool and its `results` (named arrays, in unit order).
    `parts` (unit counts of consecutive parts) with `part_done(k, rows)`: told once part k is
    in, and again if a result of it is replaced (a false one found out); `progress(done, n)`
    after every result taken."""

    def __init__(self, work: Work, stream: str, evaluator: Evaluator | None, critical: Callable | None = None,
                 parts: Sequence[int] | None = None, part_done: Callable | None = None,
                 progress: Callable | None = None):
        n = work.n
        self.results = work.blank()
        self.read = work.read
        self.progress = progress
        self.counted = np.zeros(n, dtype=bool)  # a range absorbed again counts once
        self.done = 0
        self.local_steps = 0  # agent-steps computed in process
        self.in_process = False
        self.part_done = part_done
        self.bounds = None if parts is None else np.cumsum([0, *parts])
        if parts is not None and (self.bounds[-1] != n or min(parts, default=1) < 1):
            raise ValueError(f"parts must be of one unit or more and add up to the batch's {n}")
        self.left = None if parts is None else np.array(parts, dtype=np.int64)  # units of each part not yet in
        self.batch = Batch(n, work.kind, work.body, self._absorb, work.max_units, stream=stream, blobs=work.blobs,
                           evaluator=evaluator, critical=None if critical is None else lambda: critical(self.results))

    def _absorb(self, start: int, count: int, data: bytes) -> None:
        rows = self.read(data)
        if any(len(v) != count for v in rows.values()):
            raise ValueError("result does not fit its item")
        end = start + count
        for name, v in rows.items():
            self.results[name][start:end] = v
        fresh = ~self.counted[start:end]
        self.counted[start:end] = True
        self.done += int(fresh.sum())
        if self.bounds is not None:
            first = int(np.searchsorted(self.bounds, start, side="right")) - 1
            last = int(np.searchsorted(self.bounds, end, side="left")) - 1
            for k in range(first, last + 1):
                lo, hi = self.bounds[k], self.bounds[k + 1]
                self.left[k] -= int(fresh[max(lo, start) - start:min(hi, end) - start].sum())
                if self.left[k] == 0 and self.part_done is not None:
                    self.part_done(k, {name: v[lo:hi] for name, v in self.results.items()})
        if self.progress is not None:
            self.progress(self.done, len(self.counted))

    @property
    def finished(self) -> bool:
        return self.in_process or self.batch.finished

    def compute_here(self, evaluator: Evaluator) -> None:
        """Compute every item in process, with `evaluator` (a client without a server)."""
        b = self.batch
        size = min(b.max_units, LOCAL_UNITS)
        for start in range(0, b.n, size):
            count = min(size, b.n - start)
            data, steps = evaluator.compute(b.kind, b.body(start, count), b.fetch)
            b.absorb(start, count, data)
            self.local_steps += steps
        self.in_process = True

    @property
    def agent_steps(self) -> int:
        return self.batch.agent_steps + self.local_steps

    @property
    def simulated(self) -> int:
        """The agent-steps computed for it: fewer than `agent_steps` where episodes shared a prefix."""
        return self.batch.simulated + self.local_steps

    @property
    def items(self) -> int:
        return self.batch.items

    @property
    def unverified(self) -> dict[str, list[tuple[int, int]]]:
        """Once closed: the ranges (start, count) of identities the job did not start that no
        trusted computation confirmed, by identity (empty for a trusted pool)."""
        return self.batch.unverified

    @property
    def requeued(self) -> int:
        return self.batch.requeued


class PoolClient:
    """Submits work to `server` (a PoolServer), or computes it here when there is none; every
    batch carries `evaluator`, so the pool can check results in process."""

    def __init__(self, server, evaluator: Evaluator):
        self.server, self.evaluator = server, evaluator

    def submit(self, work: Work, stream: str, critical: Callable | None = None, **kw) -> Submission:
        """Open the batch of `work` (`stream`: the batches whose units cost alike, Batch);
        `critical(results)` names the units the coordinator confirms itself (a generation's
        elites); `parts`, `part_done`, `progress` as Submission.  Without a server it is computed
        before this returns."""
        sub = Submission(work, stream, self.evaluator, critical, **kw)
        if self.server is None:
            sub.compute_here(self.evaluator)
        else:
            self.server.queue.start(sub.batch)
        return sub

    def wait(self, sub: Submission) -> None:
        """Serve the pool until `sub` is finished, then close its batch."""
        if self.server is not None:
            self.server.wait_batch(sub.batch)

    def close(self, sub: Submission) -> None:
        """Close a finished batch (one waited for along with others, as a study does)."""
        if self.server is not None:
            self.server.queue.close(sub.batch)

    def liars(self) -> set[str]:
        """The identities the pool found out (quarantined) so far: a client audits what their
        closed batches used of them (Submission.unverified)."""
        return set() if self.server is None else set(self.server.queue.peers.liars)

    def run(self, work: Work, stream: str, **kw) -> Submission:
        """Submit `work` and wait for it."""
        sub = self.submit(work, stream, **kw)
        self.wait(sub)
        return sub
