"""The worker loop: ask any job for work, compute, return the result to that job (which
answers with the next item), and hold a liveliness token so jobs can requeue our items if we
die.  Stateless: nothing survives between items."""
from __future__ import annotations

import logging
import threading
import time
from collections import deque

import zenoh

from common import keys
from common.messages import NoWork, ProtocolError, WorkItem, WorkRequest, decode_reply

from .compute import compute

log = logging.getLogger("worker")

POLL_TIMEOUT_S = 5.0
DELIVER_TIMEOUT_S = 10.0
DELIVER_TRIES = 3
MAX_IDLE_SLEEP_S = 0.5


def ask(session: zenoh.Session, key: str, payload: bytes, timeout: float) -> tuple[list[WorkItem], list[NoWork], int]:
    """One query; returns (items, no-work answers, number of replies).  Malformed replies are
    logged and dropped."""
    return _collect(session.get(key, payload=payload, timeout=timeout), key)


def _text(z) -> str:
    try:
        return z.to_string()
    except Exception:
        return "<binary>"


def _collect(handler, key: str) -> tuple[list[WorkItem], list[NoWork], int]:
    """The replies of a query sent earlier (blocks until the query is finished)."""
    items, idle, n = [], [], 0
    ns = key.split("/job/")[0]
    for reply in handler:
        n += 1
        if reply.ok is None:
            text = _text(reply.err.payload)
            (log.debug if text == "Timeout" else log.warning)("error reply on %s: %r", key, text)
            continue
        try:
            msg = decode_reply(reply.ok.payload.to_bytes())
        except ProtocolError as exc:
            log.warning("dropped a malformed reply from %s: %s", reply.ok.key_expr, exc)
            continue
        if keys.job_of(ns, str(reply.ok.key_expr)) is None:
            log.warning("dropped a reply from unexpected key %s", reply.ok.key_expr)
            continue
        (items if isinstance(msg, WorkItem) else idle).append(msg)
    return items, idle, n


def serve(session: zenoh.Session, ns: str, worker_id: str, stop: threading.Event | None = None,
          max_items: int | None = None) -> int:
    """Serve until `stop` is set (or `max_items` items are done); returns the items done.

    Pipelined: while computing an item the worker has already asked for the next one, and
    each request carries the result before it, so neither the round trip nor the result
    delivery leaves the core idle.  Only an idle worker (nothing in hand, nothing to deliver)
    sends a waiting request, which the job may hold until it has work."""
    stop = stop or threading.Event()
    token = session.liveliness().declare_token(keys.worker_token(ns, worker_id))  # keep alive
    queue: deque[WorkItem] = deque()
    done = 0
    sleep = 0.005
    result = None  # the last result, not yet delivered
    result_job = None
    try:
        while not stop.is_set() and (max_items is None or done < max_items):
            if not queue:
                if result is not None:
                    # deliver (answered at once) and take whatever comes back
                    items, idle, n = _deliver(session, ns, worker_id, result, result_job, stop)
                    result = None
                    queue.extend(items)
                    if queue:
                        continue
                items, idle, n = ask(session, keys.any_work(ns), WorkRequest(worker_id, wait=True).encode(),
                                     POLL_TIMEOUT_S)
                queue.extend(items)
                if not items:
                    retry = min((w.retry_ms for w in idle), default=None)
                    sleep = retry / 1000.0 if retry is not None else min(sleep * 2, MAX_IDLE_SLEEP_S)
                    stop.wait(sleep)
                else:
                    sleep = 0.005
                continue
            item = queue.popleft()
            # ask for the next item (and hand in the previous result) before computing this one
            key = keys.job_work(ns, item.job)
            if result is not None and result_job != item.job:
                queue.extend(_deliver(session, ns, worker_id, result, result_job, stop)[0])
                result = None
            pending = session.get(key, payload=WorkRequest(worker_id, result).encode(), timeout=DELIVER_TIMEOUT_S)
            delivered = result
            result = None
            try:
                res = compute(item)
            except (ValueError, IndexError) as exc:
                log.error("item %s/%s cannot be computed: %s", item.job, item.item, exc)
                res = None
            items, idle, n = _collect(pending, key)
            queue.extend(items)
            if delivered is not None and not n:  # the job did not answer: send the result again
                items, idle, n = _deliver(session, ns, worker_id, delivered, item.job, stop)
                queue.extend(items)
            if res is not None:
                done += 1
                result, result_job = res, item.job
        if result is not None and not stop.is_set():
            _deliver(session, ns, worker_id, result, result_job, stop)
    finally:
        token.undeclare()
    return done


def _deliver(session, ns, worker_id, result, job, stop):
    """Send a result with retries; returns the items the job answered with."""
    payload = WorkRequest(worker_id, result).encode()
    for attempt in range(DELIVER_TRIES):
        items, idle, n = ask(session, keys.job_work(ns, job), payload, DELIVER_TIMEOUT_S)
        if n:
            return items, idle, n
        log.warning("job %s did not answer (try %d of %d)", job, attempt + 1, DELIVER_TRIES)
        if stop.wait(0.2 * 2 ** attempt):
            break
    return [], [], 0
