"""The Zenoh side of a job: a queryable workers pull items from, and a liveliness watch.

Queries and liveliness changes are taken from channel handlers in our own loop (`poll`), never
in zenoh callbacks.  Every request is validated; a malformed one is answered with an error
reply, logged (rate-limited) and dropped: a bad message never stops the job.
"""
from __future__ import annotations

import logging
import time

import zenoh

from common import keys
from common.messages import NoWork, ProtocolError, WorkRequest

from .pool import WorkQueue

log = logging.getLogger("coordinator")


class PoolServer:
    def __init__(self, session: zenoh.Session, ns: str, job: str, queue: WorkQueue, events=None):
        self.session = session
        self.ns = ns
        self.job = keys.check_chunk(job, "job id")
        self.queue = queue
        self.events = events or (lambda kind, **kw: None)
        self.key = keys.job_work(ns, job)
        self.queryable = session.declare_queryable(self.key)
        self.live = session.liveliness().declare_subscriber(keys.workers(ns), history=True)
        self.alive: set[str] = set()
        self.bad_messages = 0
        self.last_request = time.monotonic()
        self._last_bad_log = 0.0

    def close(self) -> None:
        for h in (self.queryable, self.live):
            try:
                h.undeclare()
            except Exception:
                pass

    # ------------------------------------------------------------------ loop
    def poll(self, timeout: float = 0.0005) -> int:
        """Handle every waiting query and liveliness change; sleep `timeout` if there were none.
        Returns the number of queries handled."""
        handled = 0
        while True:
            sample = self.live.try_recv()
            if sample is None:
                break
            self._liveliness(sample)
        now = time.monotonic()
        n = self.queue.expire(now)
        if n:
            self.events("lease_expired", items=n)
        while True:
            query = self.queryable.try_recv()
            if query is None:
                break
            handled += 1
            with query:
                self._handle(query)
        if not handled and timeout > 0:
            time.sleep(timeout)
        return handled

    def _liveliness(self, sample) -> None:
        worker = keys.worker_of(self.ns, sample.key_expr)
        if worker is None:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            if worker not in self.alive:
                self.alive.add(worker)
                self.queue.workers.add(worker)
                self.events("worker_joined", worker=worker)
        else:
            self.alive.discard(worker)
            n = self.queue.worker_gone(worker)
            self.events("worker_left", worker=worker, requeued=n)

    def _bad(self, query, why: str) -> None:
        self.bad_messages += 1
        now = time.monotonic()
        if now - self._last_bad_log > 1.0:
            log.warning("dropped a bad request on %s: %s (%d so far)", self.key, why, self.bad_messages)
            self._last_bad_log = now
        self.events("bad_message", reason=why)
        try:
            query.reply_err(f"bad request: {why}")
        except Exception:
            pass

    def _handle(self, query) -> None:
        payload = query.payload
        if payload is None:
            self._bad(query, "empty payload")
            return
        try:
            req = WorkRequest.decode(payload.to_bytes())
        except ProtocolError as exc:
            self._bad(query, str(exc))
            return
        now = time.monotonic()
        self.last_request = now
        accepted = True
        if req.result is not None:
            res = req.result
            if res.job != self.job:
                accepted = False
                self.queue.stats.ignored += 1
            else:
                accepted = self.queue.result(res.item, self._batch_id_of(res), res, now)
        item = self.queue.request(req.worker, now)
        if item is None:
            reply = NoWork(self.job, retry_ms=10 if self.queue.batch and not self.queue.batch.finished else 50,
                           accepted=accepted).encode()
        else:
            reply = item
        query.reply(self.key, reply)

    def _batch_id_of(self, res):
        b = self.queue.batch
        if b is None:
            return None
        # GA results name their generation; episode results belong to the current batch by item id
        return res.generation if res.kind == "ga" else b.id

    # ------------------------------------------------------------------ helpers
    def wait_batch(self, no_worker_warn_s: float = 5.0, progress=None) -> None:
        """Poll until the current batch is finished; warn while no worker is connected."""
        warned_at = None
        t_start = time.monotonic()
        while not self.queue.batch.finished:
            self.poll()
            now = time.monotonic()
            if not self.alive and now - max(self.last_request, t_start) > no_worker_warn_s:
                if warned_at is None or now - warned_at > 30:
                    log.warning("no worker connected to %s for %.0f s; waiting (start `worker --connect ...`)",
                                self.ns, now - max(self.last_request, t_start))
                    self.events("no_workers")
                    warned_at = now
            if progress is not None:
                progress()
