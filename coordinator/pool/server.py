"""The Zenoh side of a job: a queryable workers pull items from, and a liveliness watch.

Queries and liveliness changes are taken from channel handlers in our own loop (`poll`), never
in zenoh callbacks.  Every request is validated; a malformed one is answered with an error
reply, logged (rate-limited) and dropped: a bad message never stops the job.
"""
from __future__ import annotations

import logging
import queue as queue_mod
import threading
import time

import zenoh

from common.wire import keys
from common.wire.envelope import NoWork, ProtocolError, Request

from .queue import WorkQueue

log = logging.getLogger("coordinator")


class PoolError(RuntimeError):
    """The pool cannot finish a batch (an item fails on every worker)."""


class PoolServer:
    def __init__(self, session: zenoh.Session, ns: str, queue: WorkQueue, events=None):
        self.session = session
        self.ns = ns
        self.job = keys.check_chunk(queue.job, "job id")
        self.queue = queue
        self.events = events or (lambda kind, **kw: None)
        self.key = keys.job_work(ns, self.job)
        self.queryable = session.declare_queryable(self.key)
        self.live = session.liveliness().declare_subscriber(keys.workers(ns), history=True)
        # a thread blocks on the queryable's channel (no busy polling); queries are handled here
        self.inbox: queue_mod.Queue = queue_mod.Queue()
        self.parked: list = []  # (query, worker, since, accepted): requests waiting for work
        self.hold_s = 1.0  # how long a request may wait for work before "no work, ask again"
        self._closed = False
        threading.Thread(target=self._receive, daemon=True, name="pool-receiver").start()
        self.alive: set[str] = set()
        self.bad_messages = 0
        self.last_request = time.monotonic()
        self._last_bad_log = 0.0

    def _receive(self) -> None:
        while not self._closed:
            try:
                q = self.queryable.recv()
            except Exception:  # the queryable was undeclared
                return
            self.inbox.put(q)

    def close(self) -> None:
        self._closed = True
        self.release_parked()
        for h in (self.queryable, self.live):
            try:
                h.undeclare()
            except Exception:
                pass

    # ------------------------------------------------------------------ loop
    def poll(self, timeout: float = 0.05) -> int:
        """Handle every waiting query and liveliness change, waiting up to `timeout` for the
        first query.  Returns the number of queries handled."""
        handled = 0
        while True:
            sample = self.live.try_recv()
            if sample is None:
                break
            self._liveliness(sample)
        n = self.queue.expire(time.monotonic())
        if n:
            self.events("lease_expired", items=n)
        self._serve_parked()
        try:
            query = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue_mod.Empty:
            return 0
        while query is not None:
            handled += 1
            self._handle(query)
            try:
                query = self.inbox.get_nowait()
            except queue_mod.Empty:
                query = None
        return handled

    def _serve_parked(self) -> None:
        """Give waiting requests the new work, or let them go after `hold_s`."""
        if not self.parked:
            return
        now = time.monotonic()
        keep = []
        for query, worker, since, accepted in self.parked:
            if now - since > self.hold_s:  # first: its asker may have stopped waiting
                self._reply(query, NoWork(self.job, retry_ms=0, accepted=accepted).encode())
                continue
            item = self.queue.request(worker, now)
            if item is not None:
                self._reply(query, item)
            else:
                keep.append((query, worker, since, accepted))
        self.parked = keep

    def release_parked(self) -> None:
        for query, _, _, accepted in self.parked:
            self._reply(query, NoWork(self.job, retry_ms=100, accepted=accepted).encode())
        self.parked = []

    def _reply(self, query, payload: bytes) -> None:
        try:
            query.reply(self.key, payload)
        except Exception as exc:  # the asker may have given up
            log.debug("reply failed: %s", exc)
        finally:
            query.drop()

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
        """Answer one request now, or park it until there is work (long poll)."""
        payload = query.payload
        if payload is None:
            self._bad(query, "empty payload")
            query.drop()
            return
        try:
            req = Request.decode(payload.to_bytes())
        except ProtocolError as exc:
            self._bad(query, str(exc))
            query.drop()
            return
        now = time.monotonic()
        self.last_request = now
        accepted = True
        if req.result is not None:
            res = req.result
            if res.job != self.job:
                accepted = False
                self.queue.stats.ignored += 1
            elif res.kind == "error":
                accepted = self.queue.fail(res)
                if accepted:
                    log.error("worker %s could not compute item %d: %s", req.worker, res.item, res.error)
                    self.events("item_failed", worker=req.worker, item=res.item, error=res.error)
            else:
                accepted = self.queue.result(res, now)
        item = self.queue.request(req.worker, now)
        if item is not None:
            self._reply(query, item)
        elif req.wait and not self._closed:
            self.parked.append((query, req.worker, now, accepted))
        else:
            self._reply(query, NoWork(self.job, retry_ms=0 if req.wait else 5, accepted=accepted).encode())

    # ------------------------------------------------------------------ helpers
    def wait_batch(self, batch, no_worker_warn_s: float = 5.0, progress=None) -> None:
        """Poll until `batch` is finished, then close it; warn while no worker is connected."""
        self.wait(lambda: batch.finished, [batch], no_worker_warn_s, progress)
        self.queue.close(batch)

    def wait(self, done, batches=None, no_worker_warn_s: float = 5.0, progress=None) -> None:
        """Poll until `done()`; raise PoolError when one of `batches` (default: every open
        batch) has failed; warn while no worker is connected."""
        warned_at = None
        t_start = time.monotonic()
        while not done():
            for b in batches if batches is not None else list(self.queue.batches.values()):
                if b.error:
                    raise PoolError(b.error)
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
