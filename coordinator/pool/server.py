"""The Zenoh side of a job: a queryable workers pull items from, a status queryable, and a
liveliness watch.

Queries and liveliness changes are taken from channel handlers in our own loop (`poll`), never
in zenoh callbacks.  Every request is validated; a malformed one is answered with an error
reply, logged and written to the events at a bounded rate, and dropped: a bad message never
stops the job.  Workers are the identities this job gives them (identities.py): a request
without a valid proof for this job gets a new identity and its credential in the reply; a proof
that does not check, or whose counter is not above the last, is refused.  Workers are counted
from their accepted results (tally.py), not from liveliness tokens or requests.  Other sessions may answer on the job's key (a
rogue in the job's place): a request addressed to another session (`Request.to`) is left to it
untouched.
"""
from __future__ import annotations

import hmac
import logging
import queue as queue_mod
import threading
import time
from collections import deque
from contextlib import contextmanager

import zenoh

from common.ops import Bucket, Limiter, StillWaiting
from common.wire import keys
from common.wire.envelope import LocalIdentity, NoWork, ProtocolError, Request, alive_tag
from common.wire.status import JobStatus

from .identities import Identities, Refused
from .queue import WorkQueue
from .tally import Tally

log = logging.getLogger("coordinator")


class PoolError(RuntimeError):
    """The pool cannot finish a batch (an item fails on every worker)."""


EVENT_EVERY_S = 1.0  # a kind of event that a client can cause at will is written at most this often


@contextmanager
def _answering(query, what: str):
    """Answer `query` in the block; an error there (the asker may have given up) is logged at
    debug level as "`what` failed", and the query is dropped in any case."""
    try:
        yield
    except Exception as exc:
        log.debug("%s failed: %s", what, exc)
    finally:
        query.drop()


def turn_away(job: str, name: str, query) -> bytes | None:
    """The answer to a query that came too late (the job is closing), so that no worker waits
    for its timeout: work requests get "no work" (returned, to reply), the others an error."""
    if name == "work":
        return NoWork(job, retry_ms=100, accepted=False).encode()
    try:
        query.reply_err("the job is closing")
    except Exception:
        pass
    return None


STARTING_NOTICE_S = 30.0  # the local workers' start is told once, within this long of the wait's start
NEW_PER_S, NEW_BURST = 200.0, 400.0  # first contacts given an identity at once: this many a second, after a burst
MAX_HELD = 10_000  # first contacts held back at once (past this, dropped: an asker that does not wait for answers)


class Newcomers:
    """The gate for first contacts (requests that prove no identity of the job) past NEW_PER_S a
    second: held for `hold_s`, then answered "ask again" without an identity.  A flood of fresh
    identities asking as fast as it is answered then asks about once per hold per asker and costs
    the job nothing else; an honest newcomer gets in within a few asks."""

    def __init__(self, job: str, rate: float = NEW_PER_S, burst: float = NEW_BURST, hold_s: float = 1.0,
                 most: int = MAX_HELD, clock=time.monotonic):
        self.bucket, self.hold_s, self.most, self.clock = Bucket(rate, burst, clock), hold_s, most, clock
        self.held: deque = deque()  # (query, since), oldest first
        self.again = NoWork(job, retry_ms=0).encode()
        self.holds = self.dropped = 0  # counted, for the summary

    def admit(self, query) -> bool:
        """True: serve it now; else it is held (or dropped, past `most`)."""
        if self.bucket.take():
            return True
        if len(self.held) >= self.most:
            self.dropped += 1
            query.drop()
        else:
            self.holds += 1
            self.held.append((query, self.clock()))
        return False

    def release(self, reply, every: bool = False) -> None:
        """Answer the held queries whose hold is over (`every`: all of them)."""
        now = self.clock()
        while self.held and (every or now - self.held[0][1] >= self.hold_s):
            reply(self.held.popleft()[0], self.again)


class Parked:
    """Requests waiting for work (an idle worker's long poll): each gets an item as soon as there
    is one for its identity, or "no work, ask again" after `hold_s`."""

    def __init__(self, job: str, queue: WorkQueue, reply, hold_s: float = 1.0):
        self.job, self.queue, self.reply, self.hold_s = job, queue, reply, hold_s
        self.waiting: list = []  # (query, identity, since, accepted, ack)

    def __bool__(self) -> bool:
        return bool(self.waiting)

    def add(self, query, worker: str, since: float, accepted: bool, ack) -> None:
        self.waiting.append((query, worker, since, accepted, ack))

    def serve(self, now: float) -> None:
        """Give waiting requests the new work, or let them go after `hold_s`."""
        keep = []
        for query, worker, since, accepted, ack in self.waiting:
            if now - since > self.hold_s:  # first: its asker may have stopped waiting
                self.reply(query, NoWork(self.job, retry_ms=0, accepted=accepted, ack=ack).encode())
                continue
            item = self.queue.request(worker, now, ack=ack)
            if item is not None:
                self.reply(query, item)
            else:
                keep.append((query, worker, since, accepted, ack))
        self.waiting = keep

    def release(self) -> None:
        """Answer every waiting request at once (the job is closing)."""
        for query, _, _, accepted, ack in self.waiting:
            self.reply(query, NoWork(self.job, retry_ms=100, accepted=accepted, ack=ack).encode())
        self.waiting = []


class PoolServer:
    def __init__(self, session: zenoh.Session, ns: str, queue: WorkQueue, describe=None, key: bytes | None = None):
        self.session = session
        self.ns = ns
        self.job = keys.check_chunk(queue.job, "job id")
        self.queue = queue
        self.events = queue.events  # (the job's events: the queue writes its own too)
        self.limit = Limiter(EVENT_EVERY_S)
        self.key = keys.job_work(ns, self.job)
        self.zid = str(session.zid())  # the session workers see as the replier (reply.replier_id)
        self.idents = Identities(self.job, self.zid, queue.peers, key=key)  # `key`: the job's worker key
        self.elsewhere = 0  # requests addressed to another session on this key, left alone
        self.queryable = session.declare_queryable(self.key)
        self.status_key = keys.job_status(ns, self.job)
        self.status_queryable = session.declare_queryable(self.status_key)
        self.blob_queryable = session.declare_queryable(keys.job_blobs(ns, self.job))
        self.blobs_served = 0
        self.live = session.liveliness().declare_subscriber(keys.workers(ns), history=True)  # counts workers
        self.held_by = session.liveliness().declare_subscriber(keys.identity_tokens(ns, self.job), history=True)
        # threads block on the queryables' channels (no busy polling); queries are handled here
        self.inbox: queue_mod.Queue = queue_mod.Queue()
        self.parked = Parked(self.job, queue, self._reply)  # requests waiting for work (long polls)
        self.newcomers = Newcomers(self.job)  # first contacts past a rate: held, then "ask again"
        self._closed = False
        self._closing = threading.Lock()  # closing and queuing a query exclude each other
        for name, qa in (("work", self.queryable), ("status", self.status_queryable), ("blob", self.blob_queryable)):
            threading.Thread(target=self._receive, args=(name, qa), daemon=True, name=f"pool-{name}").start()
        self.alive: set[str] = set()
        self.bad_messages = 0
        self.started = self.last_request = time.monotonic()
        self.heard = False  # a request has come in
        self.local_workers = 0  # worker processes this job started itself (`started_local`), each with its threads
        self.tally = Tally(self.started)  # what each worker has done for this job
        # the client's description of the job for its status: kind, name, seed, done, total, unit, eta_s
        self.describe = describe or (lambda: {"kind": "run", "name": self.job, "seed": None, "done": 0, "total": 0,
                                              "unit": "batch", "eta_s": None})

    def started_local(self, n: int) -> None:
        """`n` worker processes of this job's own are starting (open_pool)."""
        self.local_workers = n

    def _receive(self, name: str, queryable) -> None:
        while True:
            try:
                q = queryable.recv()
            except Exception:  # the session is closed
                return
            with self._closing:
                if not self._closed:
                    self.inbox.put((name, q))
                    continue
            self._reply(q, turn_away(self.job, name, q))

    def close(self) -> None:
        """Stop serving: parked and waiting requests are answered at once, and so is every query
        that arrives until the session closes.  (The queryables stay declared until then: a
        queryable cannot be undeclared while a thread waits on it.)"""
        with self._closing:
            self._closed = True
        self.parked.release()
        self.newcomers.release(self._reply, every=True)
        while True:
            try:
                name, q = self.inbox.get_nowait()
            except queue_mod.Empty:
                break
            self._reply(q, turn_away(self.job, name, q))
        for sub in (self.live, self.held_by):
            try:
                sub.undeclare()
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
        while True:
            sample = self.held_by.try_recv()
            if sample is None:
                break
            self._identity_liveliness(sample)
        now = time.monotonic()
        n = self.queue.expire(now)
        if n:
            self.throttled("lease_expired", items=n)
        if self.queue.settle(now):
            timeout = 0.0  # checks were computed here: a batch may be finished, its owner looks at once
        self.parked.serve(time.monotonic())
        self.newcomers.release(self._reply)
        try:
            got = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue_mod.Empty:
            return 0
        while got is not None:
            handled += 1
            kind, query = got
            if kind == "work":
                self._handle(query)
            elif kind == "blob":
                self._blob(query)
            else:
                self._status(query)
            try:
                got = self.inbox.get_nowait()
            except queue_mod.Empty:
                got = None
        return handled

    def _reply(self, query, payload: bytes | None) -> None:
        with _answering(query, "reply"):
            if payload is not None:
                query.reply(self.key, payload)

    def _liveliness(self, sample) -> None:
        worker = keys.worker_of(self.ns, sample.key_expr)
        if worker is None:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            if worker not in self.alive:
                self.alive.add(worker)
                self.queue.alive(worker, True)
                self.events("worker_joined", worker=worker)
        else:  # a name anyone may declare: it requeues nothing (the identity tokens do)
            self.alive.discard(worker)
            self.queue.alive(worker, False)
            self.events("worker_left", worker=worker)

    def _identity_liveliness(self, sample) -> None:
        """An identity's token came or went: gone, the identity's leases are requeued.  A token
        whose tag is not the identity's MAC (made without its key) is ignored."""
        got = keys.identity_of(self.ns, self.job, sample.key_expr)
        ident = None if got is None else self.idents.known.get(got[0])
        if ident is None or not hmac.compare_digest(alive_tag(ident.key, self.job, ident.id), got[1]):
            return
        if sample.kind != zenoh.SampleKind.PUT:
            n = self.queue.worker_gone(ident.name)
            self.events("identity_gone", worker=ident.name, requeued=n)

    def throttled(self, kind: str, **kw) -> bool:
        """Write an event a client can cause at will, at most once per EVENT_EVERY_S for its kind,
        with the `count` of those it stands for; True if written."""
        n = self.limit(kind)
        if n:
            self.events(kind, count=n, **kw)
        return bool(n)

    def _bad(self, query, why: str) -> None:
        self.bad_messages += 1
        if self.throttled("bad_message", reason=why, total=self.bad_messages):
            log.warning("dropped a bad request on %s: %s (%d so far)", self.key, why, self.bad_messages)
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
        if not req.for_session(self.zid):  # for another session answering on this key: not ours
            self.elsewhere += 1
            query.drop()
            return
        if req.result is None and self.idents.is_new(req) and not self.newcomers.admit(query):
            return
        try:
            ident, cred, forgotten = self.idents.of(req)
        except Refused as exc:
            self._bad(query, str(exc))
            query.drop()
            return
        for gone in forgotten:
            self.tally.forget(gone)
        if cred is not None:
            self.throttled("identity", worker=ident.name, identities=len(self.idents))
        now = time.monotonic()
        self.last_request, self.heard = now, True
        name = ident.name
        self.tally.seen(name, now)  # (a tally is made for a worker's first result: see below)
        accepted = True
        if req.result is not None:
            res = req.result
            if res.job != self.job:
                accepted = False
                self.queue.ignore()
            elif res.kind == "error":
                accepted = self.queue.fail(res)
                if accepted:
                    self.tally.worker(name, now).errored()
                    if self.throttled("item_failed", worker=name, item=res.item, error=res.error):
                        log.error("worker %s could not compute item %d: %s", name, res.item, res.error)
            else:
                accepted = self.queue.result(res, now)
                if accepted:
                    self.tally.delivered(self.tally.worker(name, now), res.agent_steps, now)
        if cred is not None:  # first contact: its identity and nothing more (no item is built: a flood of fresh
            # identities costs one small reply each); a worker comes back at once with its proof for work
            self._reply(query, NoWork(self.job, retry_ms=0, accepted=accepted, auth=cred).encode())
            return
        ack = self.idents.ack(ident)
        if req.keyed and ack is None:  # it holds a key and has not shown this job's: no item (it would not take it)
            self._reply(query, NoWork(self.job, retry_ms=1000, accepted=accepted).encode())
            return
        item = self.queue.request(name, now, ack=ack)
        if item is not None:
            self._reply(query, item)
        elif req.wait and not self._closed:
            self.parked.add(query, name, now, accepted, ack)
        else:
            self._reply(query, NoWork(self.job, retry_ms=0 if req.wait else 5, accepted=accepted, ack=ack).encode())

    def local_identities(self, n: int) -> list[LocalIdentity]:
        """`n` trusted identities for the worker processes this job starts itself (Identities.local)."""
        return self.idents.local(n)

    def computed(self) -> int:
        """How many workers had results accepted."""
        return self.tally.computed()

    def trust(self) -> dict:
        """What the checks of results found, for a run's summary."""
        st = self.queue.stats
        return {"liars": sorted(self.queue.peers.liars), "rechecks": st.rechecks, "confirmed": st.confirmed,
                "mismatches": st.mismatches, "evaluated_in_process": st.evaluated,
                "identities": self.idents.given, "first_contacts_held": self.newcomers.holds,
                "wrong_keys": self.idents.wrong_keys}

    def status(self) -> JobStatus:
        return self.tally.status(self.job, self.describe(), self.queue, len(self.idents))

    def _blob(self, query) -> None:
        """Answer a blob query: the bytes of an open batch's blob named in the key, else an error."""
        with _answering(query, "blob reply"):
            d = keys.blob_of(query.key_expr)
            data = None if d is None else self.queue.blob(d)
            if data is None:
                query.reply_err("unknown blob (its batch may be finished)")
            else:
                query.reply(query.key_expr, data)
                self.blobs_served += 1

    def _status(self, query) -> None:
        """Answer a status query (read-only: no genomes, nothing changes)."""
        with _answering(query, "status reply"):
            query.reply(self.status_key, self.status().encode())

    # ------------------------------------------------------------------ helpers
    def wait_batch(self, batch, no_worker_warn_s: float = 5.0, progress=None) -> None:
        """Poll until `batch` is finished, then close it; warn while no worker is connected."""
        self.wait(lambda: batch.finished, [batch], no_worker_warn_s, progress)
        self.queue.close(batch)

    def wait(self, done, batches=None, no_worker_warn_s: float = 5.0, progress=None) -> None:
        """Poll until `done()`; raise PoolError when one of `batches` (default: every open
        batch) has failed; warn while no worker is connected."""
        t_start = time.monotonic()
        waiting = StillWaiting(lambda waited: self._no_workers(waited, t_start), no_worker_warn_s,
                               every_s=30.0, since=t_start)
        while not done():
            self.poll()
            for b in batches if batches is not None else list(self.queue.batches.values()):
                if b.error:
                    raise PoolError(b.error)
            waiting.heard(self.last_request)
            if not self.alive:
                waiting.check()
            if progress is not None:
                progress()

    def _no_workers(self, waited_s: float, t_start: float) -> None:
        """The warning of a wait that has heard no worker for `waited_s` seconds."""
        said = no_workers_warning(self.local_workers, self.heard, self.ns, waited_s, time.monotonic() - t_start)
        if said:
            log.warning("%s", said)
        self.events("no_workers")


def no_workers_warning(local_workers: int, heard: bool, ns: str, waited_s: float, started_s: float) -> str | None:
    """What a wait says after hearing no worker for `waited_s` (`started_s` since it began):
    the job's own workers, not heard from yet, are starting (said once, then every 5 minutes);
    else nobody is connected."""
    if local_workers and not heard:
        if started_s < STARTING_NOTICE_S or int(started_s // 300) > int((started_s - 30) // 300):
            who = " is" if local_workers == 1 else f"s ({local_workers}) are"
            return (f"the local worker{who} starting ({started_s:.0f} s so far): on a machine's first start, and "
                    "after an update of the model's code, numba compiles the kernel once and caches it on disk, "
                    "which takes about half a minute (more on a busy machine)")
        return None
    return f"no worker connected to {ns} for {waited_s:.0f} s; waiting (start `worker --connect ...`)"
