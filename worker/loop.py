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
    items, idle, n = [], [], 0
    for reply in session.get(key, payload=payload, timeout=timeout):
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
        if keys.job_of(key.split("/job/")[0], str(reply.ok.key_expr)) is None:
            log.warning("dropped a reply from unexpected key %s", reply.ok.key_expr)
            continue
        (items if isinstance(msg, WorkItem) else idle).append(msg)
    return items, idle, n


def _text(z) -> str:
    try:
        return z.to_string()
    except Exception:
        return "<binary>"


def serve(session: zenoh.Session, ns: str, worker_id: str, stop: threading.Event | None = None,
          max_items: int | None = None) -> int:
    """Serve until `stop` is set (or `max_items` items are done); returns the items done."""
    stop = stop or threading.Event()
    token = session.liveliness().declare_token(keys.worker_token(ns, worker_id))  # keep alive
    queue: deque[WorkItem] = deque()
    done = 0
    sleep = 0.005
    try:
        while not stop.is_set() and (max_items is None or done < max_items):
            if not queue:
                items, idle, n = ask(session, keys.any_work(ns), WorkRequest(worker_id).encode(), POLL_TIMEOUT_S)
                queue.extend(items)
                if not items:
                    retry = min((w.retry_ms for w in idle), default=None)
                    sleep = retry / 1000.0 if retry is not None else min(sleep * 2, MAX_IDLE_SLEEP_S)
                    stop.wait(sleep)
                continue
            item = queue.popleft()
            try:
                result = compute(item)
            except (ValueError, IndexError) as exc:
                log.error("item %s/%s cannot be computed: %s", item.job, item.item, exc)
                continue
            done += 1
            payload = WorkRequest(worker_id, result).encode()
            for attempt in range(DELIVER_TRIES):
                items, idle, n = ask(session, keys.job_work(ns, item.job), payload, DELIVER_TIMEOUT_S)
                if n:
                    queue.extend(items)
                    break
                log.warning("job %s did not answer (try %d of %d)", item.job, attempt + 1, DELIVER_TRIES)
                if stop.wait(0.2 * 2 ** attempt):
                    break
    finally:
        token.undeclare()
    return done
