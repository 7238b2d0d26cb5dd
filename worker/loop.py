"""The worker loop: ask any job for work, compute, return the result to that job (which
answers with the next item), and hold a liveliness token so jobs can requeue our items if we
die.  Stateless in what matters: nothing an item's result depends on survives between items,
except a cache of the blobs jobs name by digest (what it lacks is fetched again; content is
checked against its name).  The loop knows envelopes only; what an item means is the business
of the `prepare(kind, body, fetch)` function it serves.  Each job gives the worker an identity
on first contact (a Credential in its reply); every later request proves it (`Credentials`)."""
from __future__ import annotations

import logging
import signal
import threading
import time
from collections import OrderedDict, deque

import zenoh

from common.wire import keys
from common.wire.codec import digest as blob_name
from common.wire.envelope import MAX_PROOFS, Credential, Item, NoWork, ProtocolError, Proof, Request, Result, decode_reply

log = logging.getLogger("worker")

POLL_TIMEOUT_S = 5.0
DELIVER_TIMEOUT_S = 10.0
DELIVER_TRIES = 3
MAX_IDLE_SLEEP_S = 0.5
NO_JOB_WARN_S = 15.0  # warn when no job has answered for this long
QUIET_S = 60.0  # refused or malformed replies are logged at most once a minute


class Limited:
    """A log line at most once per `every_s` seconds, with the count of those held back."""

    def __init__(self, every_s: float = QUIET_S):
        self.every_s = every_s
        self.last = -float("inf")
        self.held = 0

    def __call__(self, level, fmt: str, *args) -> None:
        now = time.monotonic()
        if now - self.last < self.every_s:
            self.held += 1
            return
        more = f" ({self.held} more like it since the last)" if self.held else ""
        log.log(level, fmt + more, *args)
        self.last, self.held = now, 0


_refused = Limited()


class Jobs:
    """One line when the worker joins a job (its first item) and when it leaves it (it serves
    another job, or has had nothing to do for `leave_s`: a generation barrier is not leaving),
    with the items done."""

    def __init__(self, leave_s: float = 10.0):
        self.job: str | None = None
        self.items = 0
        self.leave_s = leave_s
        self.idle_since: float | None = None

    def serving(self, job: str) -> None:
        self.idle_since = None
        if job != self.job:
            self.left()
            log.info("joined job %s", job)
            self.job, self.items = job, 0
        self.items += 1

    def idle(self) -> None:
        now = time.monotonic()
        if self.idle_since is None:
            self.idle_since = now
        elif now - self.idle_since >= self.leave_s:
            self.left()

    def left(self) -> None:
        if self.job is not None:
            log.info("left job %s after %d items", self.job, self.items)
            self.job = None


class NoJobWatch:
    """Warns every `after_s` seconds while no job has answered: the sign of a worker that cannot
    reach its router (wrong endpoint, TLS, credentials), which zenoh itself does not report, or
    of a network with no coordinator running.  `answered()` is called on every job's answer."""

    def __init__(self, endpoints=(), after_s: float = NO_JOB_WARN_S, ns: str = keys.DEFAULT_NS):
        self.endpoints = list(endpoints)
        self.after_s = after_s
        self.ns = ns
        self.session = None  # set once the session is open
        self.last = self.warned = time.monotonic()
        self._stop = threading.Event()
        self._thread = None

    def answered(self) -> None:
        self.last = time.monotonic()

    def start(self) -> "NoJobWatch":
        if self.after_s > 0 and self._thread is None:
            self._thread = threading.Thread(target=self._run, daemon=True, name="no-job-watch")
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(min(1.0, self.after_s)):
            now = time.monotonic()
            if now - self.last >= self.after_s and now - self.warned >= self.after_s:
                self.warned = now
                log.warning("%s", self.message(now - self.last))

    def _connected(self) -> bool:
        try:
            info = self.session.info
            return bool(list(info.routers_zid()) or list(info.peers_zid()))
        except Exception:
            return False

    def message(self, silent_s: float) -> str:
        head = f"no job answered for {silent_s:.0f} s: "
        if self.session is None or not self._connected():
            where = f" at {', '.join(self.endpoints)}" if self.endpoints else ""
            return head + (f"not connected to a router{where} (check endpoints, TLS, credentials; "
                           "zenoh keeps retrying)")
        return head + (f"connected, but no coordinator is running (or access control hides "
                       f"{keys.any_work(self.ns)} from this worker)")


class Credentials:
    """The identities jobs gave this worker (job -> credential and the last request counter):
    a request to one job carries that job's proof, an idle poll of every job the proofs of the
    jobs heard from most recently."""

    def __init__(self, most: int = 1000):
        self.data: OrderedDict[str, list] = OrderedDict()
        self.most = most

    def learn(self, job: str, cred: Credential) -> None:
        self.data[job] = [cred, 0]
        self.data.move_to_end(job)
        while len(self.data) > self.most:
            self.data.popitem(last=False)

    def proofs(self, job: str | None = None) -> list[Proof]:
        """Proofs for `job`, or for the most recent jobs (None); each counter goes up by one."""
        jobs = [job] if job is not None else list(self.data)[-MAX_PROOFS:]
        out = []
        for j in jobs:
            entry = self.data.get(j)
            if entry is not None:
                entry[1] += 1
                out.append(Proof.make(j, entry[0], entry[1]))
        return out


def query(session: zenoh.Session, key: str, payload: bytes, timeout: float):
    """A get whose replies arrive as they come (no consolidation): a late replier on the same
    key (a rogue queryable) cannot hold back the job's own answer."""
    return session.get(key, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)


def ask(session: zenoh.Session, key: str, payload: bytes, timeout: float,
        watch: NoJobWatch | None = None, owners: dict | None = None,
        creds: Credentials | None = None) -> tuple[list[Item], list[NoWork], int]:
    """One query; returns (items, no-work answers, number of replies).  Malformed replies are
    logged and dropped."""
    return _collect(query(session, key, payload, timeout), key, watch, owners, creds)


def _text(z) -> str:
    try:
        return z.to_string()
    except Exception:
        return "<binary>"


def _replier(reply) -> str:
    rid = getattr(reply, "replier_id", None)
    return str(getattr(rid, "zid", rid))


def _collect(handler, key: str, watch: NoJobWatch | None = None, owners: dict | None = None,
             creds: Credentials | None = None) -> tuple[list[Item], list[NoWork], int]:
    """The replies of a query sent earlier.  Returns (items, no-work answers, number of valid
    answers): error replies, such as zenoh's own "Timeout", and malformed ones do not count as
    answers.  A query to one job ends with that job's first valid answer; `owners` pins each
    job to the session that first answered for it, so that another session replying on the
    job's key is ignored."""
    items, idle = [], []
    prefix, job = key.rsplit("/job/", 1)
    job = job[: -len("/work")]
    for reply in handler:
        if reply.ok is None:
            text = _text(reply.err.payload)
            if text == "Timeout":
                log.debug("error reply on %s: %r", key, text)
            else:
                _refused(logging.WARNING, "error reply on %s: %r", key, text)
            continue
        try:
            msg = decode_reply(reply.ok.payload.to_bytes())
        except ProtocolError as exc:
            _refused(logging.WARNING, "dropped a malformed reply from %s: %s", reply.ok.key_expr, exc)
            continue
        replier = keys.job_of(prefix, str(reply.ok.key_expr))
        if replier is None or msg.job != replier or (job != "*" and replier != job):
            _refused(logging.WARNING, "dropped a reply from unexpected key %s (job %r)", reply.ok.key_expr, msg.job)
            continue
        if owners is not None:
            session = _replier(reply)
            if owners.setdefault(msg.job, session) != session:
                _refused(logging.WARNING, "dropped a reply for job %s from another session (%s)", msg.job, session)
                continue
            if len(owners) > 10_000:
                owners.pop(next(iter(owners)))
        if creds is not None and msg.auth is not None:
            creds.learn(msg.job, msg.auth)
        (items if isinstance(msg, Item) else idle).append(msg)
        if job != "*":
            break  # the job has answered: nothing else is awaited
    if watch is not None and (items or idle):
        watch.answered()
    return items, idle, len(items) + len(idle)


class BlobCache:
    """Blobs of jobs by digest (a generation's parents), the least recently used dropped past
    `max_bytes`.  A miss is fetched from the job that named the blob; a reply whose content
    does not hash to the name is ignored, so no one can plant a wrong blob."""

    def __init__(self, max_bytes: int = 256 * 1024 * 1024):
        self.max_bytes = max_bytes
        self.data: OrderedDict[bytes, bytes] = OrderedDict()
        self.size = 0

    def get(self, session, ns: str, job: str, digest: bytes, timeout: float = DELIVER_TIMEOUT_S) -> bytes:
        hit = self.data.get(digest)
        if hit is not None:
            self.data.move_to_end(digest)
            return hit
        key = keys.job_blob(ns, job, digest.hex())
        for attempt in range(DELIVER_TRIES):
            for reply in query(session, key, b"", timeout):
                if reply.ok is None:
                    continue
                data = reply.ok.payload.to_bytes()
                if blob_name(data) == digest:
                    self._keep(digest, data)
                    return data
                _refused(logging.WARNING, "dropped a blob from %s that does not match its name", reply.ok.key_expr)
            time.sleep(0.05 * 2 ** attempt)
        raise ValueError(f"blob {digest.hex()[:16]}... of job {job} could not be fetched")

    def _keep(self, digest: bytes, data: bytes) -> None:
        self.data[digest] = data
        self.size += len(data)
        while self.size > self.max_bytes and len(self.data) > 1:
            _, old = self.data.popitem(last=False)
            self.size -= len(old)


BUDGET_BASE_S = 60.0  # every item's time budget: this...
BUDGET_MIN_RATE = 1e6  # ...plus its most agent-steps at this rate (about a tenth of a core's)


class OverBudget(Exception):
    """An item ran over its time budget: its computation cannot be stopped, so the process
    must go (its job has been told)."""


def run_item(prepare, item: Item, fetch=None, base_s: float = BUDGET_BASE_S, rate: float = BUDGET_MIN_RATE) -> Result:
    """The Result of one item, or an error result if it cannot be computed (a bad item must not
    kill the worker; its job is told).  `prepare(kind, body, fetch) -> (run, most agent-steps)`,
    `fetch(digest) -> bytes` giving the blobs of the item's job: the item is decoded here (and
    the blobs it names fetched) and computed on a helper thread, for at most base_s + steps /
    rate seconds.
    Meanwhile SIGTERM (and an unhandled Ctrl-C) end the process at once: the kernel cannot be
    interrupted, and the job requeues a dead worker's items.  Raises OverBudget, with the error
    result to deliver, when the time is up."""
    t0 = time.perf_counter()

    def error(text):
        _refused(logging.ERROR, "item %s/%s cannot be computed: %s", item.job, item.item, text)
        return Result(item.job, item.item, item.batch, item.lease, "error", error=text)

    try:
        run, steps = prepare(item.kind, item.body, fetch)
    except Exception as exc:
        return error(f"{type(exc).__name__}: {exc}")
    budget = base_s + steps / rate
    box: dict = {}
    done = threading.Event()

    def target():
        try:
            box["out"] = run()
        except BaseException as exc:
            box["err"] = exc
        finally:
            done.set()

    saved = {}
    if threading.current_thread() is threading.main_thread():
        saved = {s: signal.signal(s, signal.SIG_DFL) for s in (signal.SIGTERM, signal.SIGINT)
                 if s == signal.SIGTERM or signal.getsignal(s) is signal.default_int_handler}
    try:
        threading.Thread(target=target, daemon=True, name="kernel").start()
        finished = done.wait(budget)
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    if not finished:
        raise OverBudget(error(f"the item ran over its time budget of {budget:.0f} s "
                               f"({steps:,} agent-steps at most)"))
    if "err" in box:
        exc = box["err"]
        return error(f"{type(exc).__name__}: {exc}")
    body, work = box["out"]
    return Result(item.job, item.item, item.batch, item.lease, "ok", work=int(work),
                  elapsed_s=min(time.perf_counter() - t0, 86_400.0), body=body)


def serve(session: zenoh.Session, ns: str, worker_id: str, prepare, stop: threading.Event | None = None,
          max_items: int | None = None, watch: NoJobWatch | None = None) -> int:
    """Serve until `stop` is set (or `max_items` items are done); returns the items done.
    `prepare(kind, body, fetch) -> (run, most agent-steps)` is the compute function (see run_item);
    an item over its time budget is reported to its job and raises OverBudget.

    Pipelined: while computing an item the worker has already asked for the next one, and
    each request carries the result before it, so neither the round trip nor the result
    delivery leaves the core idle.  Only an idle worker (nothing in hand, nothing to deliver)
    sends a waiting request, which the job may hold until it has work.  While no job answers,
    `watch` (by default a NoJobWatch started here) warns."""
    stop = stop or threading.Event()
    own_watch = watch is None
    if own_watch:
        watch = NoJobWatch(ns=ns).start()
    watch.session = session
    token = session.liveliness().declare_token(keys.worker_token(ns, worker_id))  # keep alive
    queue: deque[Item] = deque()
    done = 0
    sleep = 0.005
    result = None  # the last result, not yet delivered
    result_job = None
    jobs = Jobs()
    owners: dict[str, str] = {}  # job -> the session that answers for it
    blobs = BlobCache()
    creds = Credentials()
    try:
        while not stop.is_set() and (max_items is None or done < max_items):
            if not queue:
                if result is not None:
                    # deliver (answered at once) and take whatever comes back
                    items, idle, n = _deliver(session, ns, worker_id, result, result_job, stop, watch, owners, creds)
                    result = None
                    queue.extend(items)
                    if queue:
                        continue
                items, idle, n = ask(session, keys.any_work(ns),
                                     Request(worker_id, wait=True, auth=creds.proofs()).encode(),
                                     POLL_TIMEOUT_S, watch, owners, creds)
                queue.extend(items)
                if not items:
                    jobs.idle()
                    retry = min((w.retry_ms for w in idle), default=None)
                    sleep = retry / 1000.0 if retry is not None else min(max(sleep, 0.005) * 2, MAX_IDLE_SLEEP_S)
                    stop.wait(sleep)
                else:
                    sleep = 0.005
                continue
            item = queue.popleft()
            jobs.serving(item.job)
            # ask for the next item (and hand in the previous result) before computing this one
            key = keys.job_work(ns, item.job)
            if result is not None and result_job != item.job:
                queue.extend(_deliver(session, ns, worker_id, result, result_job, stop, watch, owners, creds)[0])
                result = None
            pending = query(session, key, Request(worker_id, result, auth=creds.proofs(item.job)).encode(),
                            DELIVER_TIMEOUT_S)
            delivered = result
            result = None
            try:
                res = run_item(prepare, item, lambda d, job=item.job: blobs.get(session, ns, job, d))
            except OverBudget as over:  # tell the job, then let a fresh process take over
                _collect(pending, key, watch, owners, creds)
                _deliver(session, ns, worker_id, over.args[0], item.job, stop, watch, owners, creds)
                raise
            items, idle, n = _collect(pending, key, watch, owners, creds)
            queue.extend(items)
            if delivered is not None and not n:  # the job did not answer: send the result again
                items, idle, n = _deliver(session, ns, worker_id, delivered, item.job, stop, watch, owners, creds)
                queue.extend(items)
            done += res.kind != "error"
            result, result_job = res, item.job
        if result is not None and not stop.is_set():
            _deliver(session, ns, worker_id, result, result_job, stop, watch, owners, creds)
    finally:
        jobs.left()
        token.undeclare()
        if own_watch:
            watch.stop()
    return done


def _deliver(session, ns, worker_id, result, job, stop, watch=None, owners=None, creds=None):
    """Send a result with retries; returns the items the job answered with."""
    for attempt in range(DELIVER_TRIES):
        payload = Request(worker_id, result, auth=creds.proofs(job) if creds is not None else []).encode()
        items, idle, n = ask(session, keys.job_work(ns, job), payload, DELIVER_TIMEOUT_S, watch, owners, creds)
        if n:
            return items, idle, n
        log.warning("job %s did not answer (try %d of %d)", job, attempt + 1, DELIVER_TRIES)
        if stop.wait(0.2 * 2 ** attempt):
            break
    return [], [], 0
