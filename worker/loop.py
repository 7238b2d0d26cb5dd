"""The worker loop: ask any job for work, compute, return the result to that job (which
answers with the next item), and hold a liveliness token so jobs can requeue our items if we
die.  Stateless in what matters: nothing an item's result depends on survives between items,
except a cache of the blobs jobs name by digest (what it lacks is fetched again; content is
checked against its name).  The loop knows envelopes only; what an item means is the business
of the `prepare(kind, body, fetch)` function it serves.

The pipeline is `Serving` (at the end of this file; `serve()` runs it): receive an item, compute
it while the next one is already asked for, deliver its result with the next request.  The
classes before it are its parts, in the order an item meets them: `Answers` reads a query's
replies, `Sessions` and `Credentials` tell the answering sessions apart and prove the identity
each job gave the worker on first contact, `Poll` is an idle worker's waiting request,
`BlobCache` the blobs, `Hand` the items held, `JobLog` and `NoJobWatch` what it logs.

Why sessions matter: anyone may answer on a job's key in its place (a rogue).  So the worker
knows each answer by the Zenoh session that sent it: it takes at most one answer per session
and job from a query, keeps the identities of each session apart, and addresses every request
that carries a result, or asks for the next item, to the session whose item it was
(`Request.to`; a job ignores requests addressed to another session, the worker every other
session's answer to them).  The answering sessions share the worker's time: the next item is
the one of the session given the least of it lately (its items' compute, the waits for its
answers), so a session that answers "no work", garbage, bogus or costly items gets its share of
the worker's time and no more (`Hand`; `Sessions` logs once a job answered by several sessions).
No item may ask for more than MAX_ITEM_AGENT_STEPS (common/wire/tmaze.py): a larger one is
refused at its decode.  A worker with a job's key (`worker --key`) serves that job alone."""
from __future__ import annotations

import hmac
import logging
import signal
import threading
import time
from collections import OrderedDict, deque
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as futures_wait

import zenoh

from common.ops import StillWaiting, ThrottledLog
from common.wire import keys
from common.wire.codec import digest as blob_name
from common.wire.envelope import (MAX_PROOFS, Credential, Item, NoWork, ProtocolError, Proof, Request, Result, decode_reply,
                                  member_mac)

log = logging.getLogger("worker")

POLL_TIMEOUT_S = 5.0
DELIVER_TIMEOUT_S = 10.0
DELIVER_TRIES = 3
MAX_IDLE_SLEEP_S = 0.5  # also the longest a "no work" answer's retry_ms makes an idle worker wait
QUICK_POLL_S = 0.1  # an idle poll over sooner than this was held by no job: back off even on retry_ms 0
MAX_JOBS_PER_SESSION = 4  # answers one session may give to one query (one per job)
MAX_IN_HAND = 4  # items of one session the worker holds (a job leases at most 4 to one identity)
RECENT_S = 10.0  # a (job, session) that gave an item this recently and has none in hand gets idle turns
SHARE_HALF_LIFE_S = 10.0  # the worker's time a session was given counts half this much later (Hand)
GRACE_S = 0.3  # how long a worker waits for a job between generations rather than serve one that had more...
WAIT_STEP_S = 0.005  # ...looking at the answers this often
REFUSED_S = 0.1  # an item that cannot be computed counts as this much of the worker's time at least (Hand)
NO_JOB_WARN_S = 15.0  # warn when no job has answered for this long
QUIET_S = 60.0  # refused or malformed replies are logged at most once a minute


_refused = ThrottledLog(log, QUIET_S)
REMEMBERED = 1000  # entries a worker keeps of each kind of memory about sessions (the oldest go first)


def _remember(od: OrderedDict, key, value, most: int = REMEMBERED):
    """od[key] = value, as the most recent entry, the oldest dropped past `most`; returns value."""
    od[key] = value
    od.move_to_end(key)
    while len(od) > most:
        od.popitem(last=False)
    return value


class JobLog:
    """One line when the worker joins a job (its first item) and one when it leaves it (no item
    of it for `leave_s`: a generation barrier is not leaving), with the items done.  Several jobs
    may be served at once (items of every answering job are computed in turn)."""

    def __init__(self, leave_s: float = 10.0, most: int = 1000):
        self.active: OrderedDict[str, list] = OrderedDict()  # job -> [items, last item's time]
        self.leave_s = leave_s
        self.most = most

    def serving(self, job: str) -> None:
        now = time.monotonic()
        entry = self.active.get(job)
        if entry is None:
            log.info("joined job %s", job)
            entry = self.active[job] = [0, now]
        entry[0] += 1
        entry[1] = now
        self.active.move_to_end(job)
        self._leave(now)

    def idle(self) -> None:
        self._leave(time.monotonic())

    def _leave(self, now: float) -> None:
        for job, (items, last) in list(self.active.items()):
            if now - last >= self.leave_s or len(self.active) > self.most:
                self._left(job)

    def _left(self, job: str) -> None:
        items, _ = self.active.pop(job)
        log.info("left job %s after %d items", job, items)

    def left(self) -> None:
        for job in list(self.active):
            self._left(job)


class NoJobWatch:
    """Warns every `after_s` seconds while no job has answered: the sign of a worker that cannot
    reach its router (wrong endpoint, TLS, credentials), which zenoh itself does not report, or
    of a network with no coordinator running.  `answered()` is called on every job's answer."""

    def __init__(self, endpoints=(), after_s: float = NO_JOB_WARN_S, ns: str = keys.DEFAULT_NS):
        self.endpoints = list(endpoints)
        self.ns = ns
        self.session = None  # set once the session is open
        self.waiting = StillWaiting(lambda silent_s: log.warning("%s", self.message(silent_s)), after_s)

    def answered(self) -> None:
        self.waiting.heard()

    def start(self) -> "NoJobWatch":
        self.waiting.start("no-job-watch")
        return self

    def stop(self) -> None:
        self.waiting.stop()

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
    """The identities jobs gave this worker, one per job and answering session ((job, session)
    -> credential and the last request counter): a request to one session of a job carries the
    proof of the identity that session gave, an idle poll of every job the proofs of the
    (job, session) pairs heard from most recently.  Each proof names its session, so that an
    identity a rogue hands out for a real job's id never stands in for the real one.  With a job
    key (`worker --key`), every proof also shows the key, and only items whose job proves it back
    are taken (`admits`): the worker serves that job alone."""

    def __init__(self, most: int = 1000, declare=None, job_key: bytes | None = None):
        self.data: OrderedDict[tuple, list] = OrderedDict()
        self.most = most
        self.job_key = job_key
        self.met: list[tuple] = []  # (job, session) pairs that gave a new identity since `take_met`
        self.declare = declare  # (job, credential) -> the identity's liveliness token, held while it is known
        self.tokens: dict[tuple, object] = {}

    def learn(self, job: str, session: str | None, cred: Credential, counter: int = 0) -> None:
        pair = (job, session)
        old = self.data.get(pair)
        self.data[pair] = [cred, counter]
        self.data.move_to_end(pair)
        if old is None or old[0] != cred:
            if len(self.met) < self.most:
                self.met.append(pair)
            self._withdraw(pair)
            if self.declare is not None:
                try:
                    self.tokens[pair] = self.declare(job, cred)
                except Exception as exc:  # (the job then requeues by lease timeout alone)
                    log.debug("identity token for %s not declared: %s", job, exc)
        while len(self.data) > self.most:
            gone, _ = self.data.popitem(last=False)
            self._withdraw(gone)

    def take_met(self) -> list[tuple]:
        """The (job, session) pairs that gave a new identity since the last call: a job's first
        answer is an identity and no item, so that job is to be asked again at once."""
        met, self.met = self.met, []
        return met

    def _withdraw(self, pair: tuple) -> None:
        token = self.tokens.pop(pair, None)
        if token is not None:
            try:
                token.undeclare()
            except Exception:
                pass

    def close(self) -> None:
        """Withdraw every identity token."""
        for pair in list(self.tokens):
            self._withdraw(pair)

    def proofs(self, job: str | None = None, session: str | None = None) -> list[Proof]:
        """The proof for `job` at `session`, or for the most recent pairs (job None); each
        counter goes up by one."""
        pairs = [(job, session)] if job is not None else list(self.data)[-MAX_PROOFS:]
        out = []
        for j, sid in pairs:
            entry = self.data.get((j, sid))
            if entry is not None:
                entry[1] += 1
                out.append(Proof.make(j, entry[0], entry[1], sid, self.job_key))
        return out

    def admits(self, msg, session: str | None) -> bool:
        """Whether a job's reply may be served: always without a key; with one, only when the
        reply proves the key back for the identity that session gave us."""
        if self.job_key is None:
            return True
        entry = self.data.get((msg.job, session))
        if entry is None or msg.ack is None:
            return False
        return hmac.compare_digest(msg.ack, member_mac(self.job_key, msg.job, entry[0].id, session, "ack"))


class Sessions:
    """The Zenoh sessions that have answered for each job (job -> session ids, in the order
    first heard; bounded).  A job answered by more than one session is logged once: another client
    answers on its key (a rogue in the job's place, or a job id made up twice)."""

    def __init__(self, most_jobs: int = 1000, per_job: int = 16):
        self.data: OrderedDict[str, list[str]] = OrderedDict()
        self.most_jobs, self.per_job = most_jobs, per_job

    def seen(self, job: str, session: str | None) -> None:
        if session is None:
            return
        got = self.data.get(job)
        if got is None:
            got = _remember(self.data, job, [], self.most_jobs)
        if session in got or len(got) >= self.per_job:
            return
        got.append(session)
        if len(got) == 2:
            log.warning("job %s is answered by 2 sessions (%s): another client answers on its key; each "
                        "session gets only the requests for its own items, and its turn", job, ", ".join(got))


def query(session: zenoh.Session, key: str, payload: bytes, timeout: float, everyone: bool = False):
    """A get whose replies arrive as they come (no consolidation): a late replier on the same key
    (a rogue queryable) cannot hold back the job's own answer, nor replace it.  `everyone`: the
    query reaches every queryable on the key (target ALL), so that every session answering for a
    job is heard (work queries)."""
    kw = {"target": zenoh.QueryTarget.ALL} if everyone else {}
    return session.get(key, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE, **kw)


def ask(session: zenoh.Session, key: str, payload: bytes, timeout: float, to: str | None = None,
        watch: NoJobWatch | None = None, sessions: Sessions | None = None,
        creds: Credentials | None = None) -> tuple[list[tuple[Item, str | None]], list[NoWork], int]:
    """One query (for the session `to`, or any); returns ((item, its session) pairs, no-work
    answers, number of answers).  Malformed replies are logged and dropped."""
    return _collect(query(session, key, payload, timeout, everyone=True), key, to, watch, sessions, creds)


def _text(z) -> str:
    try:
        return z.to_string()
    except Exception:
        return "<binary>"


def _replier(reply) -> str | None:
    """The Zenoh session that sent a reply (its id as zenoh prints it), or None."""
    rid = getattr(reply, "replier_id", None)
    if rid is None:
        return None
    zid = getattr(rid, "zid", None)
    return None if zid is None else str(zid)


class Answers:
    """The answers to one query, judged one reply at a time (`feed`): (item, session) pairs and
    no-work answers; error replies, such as zenoh's own "Timeout", and malformed ones do not count
    as answers.  A query for the session `to` takes that session's answer only and is over with
    its first reply; every other session's reply to it is dropped unread (an honest job does not
    answer a request for another session: a rogue answering on the job's key in its place does).
    A query for any session (the idle poll) takes at most one answer per session and job, and
    MAX_JOBS_PER_SESSION per session."""

    def __init__(self, key: str, to: str | None = None, watch: NoJobWatch | None = None,
                 sessions: Sessions | None = None, creds: Credentials | None = None):
        self.key, self.to, self.watch, self.sessions, self.creds = key, to, watch, sessions, creds
        self.prefix, job = key.rsplit("/job/", 1)
        self.job = job[: -len("/work")]
        self.taken: dict = {}  # session -> the jobs it answered for in this query
        self.items: list = []
        self.idle: list[NoWork] = []
        self.n = 0

    def take(self) -> tuple[list, list]:
        """The answers fed since the last take."""
        items, idle = self.items, self.idle
        self.items, self.idle = [], []
        return items, idle

    def feed(self, reply) -> bool:
        """Judge one reply; True when nothing more is awaited (the session asked has answered)."""
        sid = _replier(reply)
        key, to = self.key, self.to
        if to is not None and sid != to:
            if reply.ok is not None:
                other = keys.job_of(self.prefix, str(reply.ok.key_expr))
                if self.sessions is not None and other is not None and other == self.job:
                    self.sessions.seen(other, sid)  # it answers for the job, in its place
                _refused(logging.WARNING, "dropped a reply on %s from session %s: the request was for session %s",
                         reply.ok.key_expr, sid, to)
            return False
        if reply.ok is None:
            text = _text(reply.err.payload)
            if text == "Timeout":
                log.debug("error reply on %s: %r", key, text)
            else:
                _refused(logging.WARNING, "error reply on %s: %r", key, text)
            return to is not None and sid == to  # the session asked has answered (with an error)
        try:
            msg = decode_reply(reply.ok.payload.to_bytes())
        except ProtocolError as exc:
            _refused(logging.WARNING, "dropped a malformed reply from %s: %s", reply.ok.key_expr, exc)
            return False
        replier = keys.job_of(self.prefix, str(reply.ok.key_expr))
        if replier is None or msg.job != replier or (self.job != "*" and replier != self.job):
            _refused(logging.WARNING, "dropped a reply from unexpected key %s (job %r)", reply.ok.key_expr, msg.job)
            return False
        answered = self.taken.setdefault(sid, set())
        if msg.job in answered or len(answered) >= MAX_JOBS_PER_SESSION:
            _refused(logging.WARNING, "dropped another answer of session %s for job %s to one query", sid, msg.job)
            return False
        answered.add(msg.job)
        if self.sessions is not None:
            self.sessions.seen(msg.job, sid)
        if self.creds is not None and msg.auth is not None:
            self.creds.learn(msg.job, sid, msg.auth)
        if self.creds is not None and not self.creds.admits(msg, sid):
            if msg.auth is None and (isinstance(msg, Item) or msg.accepted):  # (not a first contact's answer, which
                # cannot prove it yet, nor a closing job's "no work", which is not read)
                _refused(logging.WARNING, "job %s (session %s) does not prove the worker key: it is not served "
                                          "(is it the job whose RUN_DIR/worker.key was given?)", msg.job, sid)
            if isinstance(msg, Item):  # refused: it costs its decode and nothing more
                return to is not None
        if isinstance(msg, Item):
            self.items.append((msg, sid))
        else:
            self.idle.append(msg)
        self.n += 1
        if self.watch is not None:
            self.watch.answered()
        return to is not None  # the session asked has answered: nothing else is awaited


def _collect(handler, key: str, to: str | None = None, watch: NoJobWatch | None = None,
             sessions: Sessions | None = None, creds: Credentials | None = None):
    """The answers of a query sent earlier (see Answers), waiting for its end or, for a query to
    one session, that session's first reply: ((item, session) pairs, no-work answers, number of
    valid answers)."""
    answers = Answers(key, to, watch, sessions, creds)
    for reply in handler:
        if answers.feed(reply):
            break
    return answers.items, answers.idle, answers.n


class Poll:
    """A waiting request to every job (`{ns}/job/*/work`), its answers taken as they come: the
    worker does not wait for every session to end the query (a rogue may hold it until its
    timeout), only, when it has nothing to do, for the first item."""

    def __init__(self, session, ns: str, payload: bytes, watch=None, sessions=None, creds=None,
                 timeout: float = POLL_TIMEOUT_S):
        key = keys.any_work(ns)
        self.handler = query(session, key, payload, timeout, everyone=True)
        self.answers = Answers(key, None, watch, sessions, creds)
        self.done = False
        self.retry: list[int] = []  # the retry_ms of every no-work answer
        self.sent = time.monotonic()

    def drain(self, block: bool = False) -> list:
        """The items that have arrived; `block`: wait for the first item, or the query's end."""
        while not self.done:
            try:
                reply = self.handler.recv() if block else self.handler.try_recv()
            except Exception:  # the query is over (zenoh: "channel is empty and closed")
                self.done = True
                break
            if reply is None:
                break
            self.answers.feed(reply)
            if block and self.answers.items:
                break
        items, idle = self.answers.take()
        self.retry += [w.retry_ms for w in idle]
        return items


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


class Prepared:
    """An item decoded (its genomes rebuilt, its blobs fetched) and ready to compute: its Job
    (common/compute.py: pieces, how to combine them, its most agent-steps), or the error result
    of an item that cannot be computed; and the seconds its preparation took (they count in its
    reported compute time)."""

    __slots__ = ("item", "job", "error", "prep_s")

    def __init__(self, item: Item, job=None, error: Result | None = None, prep_s: float = 0.0):
        self.item, self.job, self.error, self.prep_s = item, job, error, prep_s


def _error(item: Item, text: str) -> Result:
    _refused(logging.ERROR, "item %s/%s cannot be computed: %s", item.job, item.item, text)
    return Result(item.job, item.item, item.batch, item.lease, "error", error=text)


def prepare_item(prepare, item: Item, fetch=None) -> Prepared:
    """Decode `item` with `prepare(kind, body, fetch) -> Job` (`fetch(digest) -> bytes` gives the
    blobs of the item's job); a bad item becomes its error result: it must not kill the worker
    (its job is told)."""
    t0 = time.perf_counter()
    try:
        job = prepare(item.kind, item.body, fetch)
    except Exception as exc:
        return Prepared(item, error=_error(item, f"{type(exc).__name__}: {exc}"))
    return Prepared(item, job, prep_s=time.perf_counter() - t0)


def _timed(fn):
    t0 = time.perf_counter()
    return fn(), time.perf_counter() - t0


class Kernel:
    """The compute threads of a worker process (started once), which take the pieces of every
    item in the order they come: an item started while another's last pieces still run keeps the
    threads busy across it.  Each item may take at most base_s + steps / rate seconds from its
    start."""

    def __init__(self, threads: int = 1, base_s: float = BUDGET_BASE_S, rate: float = BUDGET_MIN_RATE):
        self.threads, self.base_s, self.rate = max(1, threads), base_s, rate
        self.pool = ThreadPoolExecutor(self.threads, thread_name_prefix="kernel")

    def start(self, p: Prepared):
        """Queue the pieces of `p` (None for an item that cannot be computed)."""
        if p.error is not None:
            return None
        return time.monotonic(), [self.pool.submit(_timed, f) for f in p.job.pieces]

    def result(self, p: Prepared, started) -> Result:
        """The Result of `p`, started as `started`, waited for here.  Meanwhile SIGTERM (and an
        unhandled Ctrl-C) end the process at once: the kernel cannot be interrupted, and the job
        requeues a dead worker's items.  Raises OverBudget, with the error result to deliver,
        when the time is up.  Its reported compute time is its preparation and its pieces'
        thread-seconds over the threads (what it cost the worker, however it overlapped)."""
        if started is None:
            return p.error
        item = p.item
        t0, futures = started
        budget = self.base_s + p.job.steps / self.rate
        saved = {}
        if threading.current_thread() is threading.main_thread():
            saved = {s: signal.signal(s, signal.SIG_DFL) for s in (signal.SIGTERM, signal.SIGINT)
                     if s == signal.SIGTERM or signal.getsignal(s) is signal.default_int_handler}
        try:
            _, late = futures_wait(futures, timeout=max(0.0, t0 + budget - time.monotonic()))
            if late:
                raise OverBudget(_error(item, f"the item ran over its time budget of {budget:.0f} s "
                                              f"({p.job.steps:,} agent-steps at most)"))
            done = [f.result() for f in futures]
            body, agent_steps, simulated = p.job.combine([v for v, _ in done])
        except OverBudget:
            raise
        except Exception as exc:
            return _error(item, f"{type(exc).__name__}: {exc}")
        finally:
            for s, h in saved.items():
                signal.signal(s, h)
        run_s = sum(s for _, s in done) / self.threads
        return Result(item.job, item.item, item.batch, item.lease, "ok", agent_steps=int(agent_steps),
                      elapsed_s=min(p.prep_s + run_s, 86_400.0), body=body, simulated=int(simulated))

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


def run_item(prepare, item: Item, fetch=None, base_s: float = BUDGET_BASE_S, rate: float = BUDGET_MIN_RATE) -> Result:
    """The Result of one item, prepared and computed here and now (prepare_item, then a Kernel
    with this budget), or its error result; raises OverBudget."""
    k = Kernel(1, base_s, rate)
    try:
        p = prepare_item(prepare, item, fetch)
        return k.result(p, k.start(p))
    finally:
        k.close()


class Hand:
    """The items the worker holds, by the session that leased them (at most MAX_IN_HAND each: an
    honest job leases no more to one identity, a rogue's extra items are dropped), and whose turn
    is next: the session given the least of the worker's time lately (`used`: seconds of its turns
    and deliveries, `charge`d as they end, halved every SHARE_HALF_LIFE_S), so that every session
    with items gets the same share of the worker's time, however many items it pushes and
    however costly each is (within MAX_ITEM_AGENT_STEPS); on a tie, the one served least
    recently.  An item that cannot be computed counts as REFUSED_S at least: a session answering
    with items a worker refuses (past the item bound, malformed) gets few turns, not half of them.
    A session first heard starts level with the least served one in hand: making new sessions buys
    no extra turns.  `awaited` names a job worth a short wait before another session's item."""

    def __init__(self, most: int = MAX_IN_HAND, clock=time.monotonic):
        self.by: OrderedDict[str | None, deque] = OrderedDict()
        self.most = most
        self.clock = clock
        self.recent: OrderedDict[tuple, float] = OrderedDict()  # (job, session) -> when it last gave an item
        self.used: OrderedDict[str | None, list] = OrderedDict()  # session -> [decayed seconds, as of when]
        self.dead: OrderedDict[tuple, None] = OrderedDict()  # (job, session) pairs that answered no delivery

    def __bool__(self) -> bool:
        return bool(self.by)

    def add(self, items) -> int:
        """Keep (item, session) pairs; returns how many came from a (job, session) with none in hand."""
        fresh = 0
        now = self.clock()
        for item, sid in items:
            q = self.by.get(sid)
            if q is None:
                if sid not in self.used:
                    _remember(self.used, sid, [min((self.share(s, now) for s in self.by), default=0.0), now])
                q = self.by[sid] = deque()
            if len(q) >= self.most:
                _refused(logging.WARNING, "dropped an item of job %s from session %s: %d of its items in hand already",
                         item.job, sid, len(q))
                continue
            fresh += not self.holds((item.job, sid))
            self.dead.pop((item.job, sid), None)  # it answers again
            q.append(item)
            _remember(self.recent, (item.job, sid), now)
        return fresh

    def share(self, sid: str | None, now: float) -> float:
        """The seconds of the worker's time `sid` was given, decayed to `now`."""
        got = self.used.get(sid)
        if got is None:
            return 0.0
        return got[0] * 0.5 ** ((now - got[1]) / SHARE_HALF_LIFE_S)

    def charge(self, sid: str | None, seconds: float) -> None:
        """`sid` took `seconds` of the worker (an item's turn, a delivery and its wait)."""
        now = self.clock()
        _remember(self.used, sid, [self.share(sid, now) + max(0.0, seconds), now])

    def holds(self, pair: tuple) -> bool:
        return any(it.job == pair[0] for it in self.by.get(pair[1], ()))

    def drop(self, pair: tuple) -> int:
        """Drop the items of (job, session) `pair`, gone (`dead` until it gives an item again);
        returns how many."""
        _remember(self.dead, pair, None)
        self.recent.pop(pair, None)  # (no wait for it, no turn)
        job, sid = pair
        q = self.by.get(sid)
        if not q:
            return 0
        keep = deque(it for it in q if it.job != job)
        if keep:
            self.by[sid] = keep
        else:
            del self.by[sid]
        return len(q) - len(keep)

    def met(self, pairs) -> None:
        """(job, session) pairs that have just given us an identity: their turn is due, as if they
        had given an item (their work comes to the request that proves the identity)."""
        now = self.clock()
        for pair in pairs:
            _remember(self.recent, pair, now)

    def _next(self) -> str | None:
        """The session whose turn it is (min keeps the first of equals: the least recently served)."""
        now = self.clock()
        return min(self.by, key=lambda sid: self.share(sid, now))

    def peek(self) -> tuple[Item, str | None] | None:
        """The (item, session) `pop` would return now."""
        if not self.by:
            return None
        sid = self._next()
        return self.by[sid][0], sid

    def pop(self) -> tuple[Item, str | None]:
        sid = self._next()
        q = self.by.pop(sid)
        item = q.popleft()
        if q:
            self.by[sid] = q  # at the end: of equals, the other sessions' turns come first
        return item, sid

    def awaited(self) -> tuple | None:
        """A (job, session) that gave items lately, has none in hand now and had less of the
        worker than the session whose item is next (a job between two generations while a rogue
        keeps items in hand): worth a short wait, which is then its time.  None if there is none."""
        if not self.by:
            return None
        now = self.clock()
        nxt = self._next()
        bar = self.share(nxt, now)
        for (job, sid), t in reversed(self.recent.items()):
            if now - t >= RECENT_S:
                break
            if sid != nxt and sid not in self.by and self.share(sid, now) < bar:
                return job, sid
        return None

    def starved(self) -> bool:
        """Whether a (job, session) that gave items lately has none in hand (its turn is due)."""
        now = self.clock()
        return any(now - t < RECENT_S and not self.holds(p) for p, t in self.recent.items())


def serve(session: zenoh.Session, ns: str, worker_id: str, prepare, stop: threading.Event | None = None,
          max_items: int | None = None, watch: NoJobWatch | None = None, identities=(), threads: int = 1,
          job_key: bytes | None = None) -> int:
    """Serve until `stop` is set (or `max_items` items are done); returns the items done.
    `prepare(kind, body, fetch) -> Job` is the compute function (see prepare_item), its pieces
    computed on `threads` threads;
    an item over its time budget is reported to its job and raises OverBudget.  While no job
    answers, `watch` (by default a NoJobWatch started here) warns.  `identities` (LocalIdentity)
    are the ones a job gave this process at its start; with `job_key` (a job's worker key) it
    serves only the jobs that hold that key, as one of theirs.  See Serving for the steps."""
    stop = stop or threading.Event()
    own_watch = watch is None
    if own_watch:
        watch = NoJobWatch(ns=ns).start()
    watch.session = session
    token = session.liveliness().declare_token(keys.worker_token(ns, worker_id))  # keep alive (counts us)
    serving = Serving(session, ns, worker_id, prepare, stop, watch, threads, job_key)
    for ident in identities:  # its counter starts at the clock: a restarted process still counts upward
        serving.creds.learn(ident.job, ident.session, ident.cred, time.time_ns())
    try:
        return serving.run(max_items)
    finally:
        serving.jobs.left()
        serving.kernel.close()
        serving.creds.close()
        token.undeclare()
        if own_watch:
            watch.stop()


class Serving:
    """What one serve() holds, and its steps.

    Pipelined: while computing an item the worker has already asked its session for the next
    one, and each request carries the result of the session's item before it, so neither the
    round trip nor the result delivery leaves the core idle.  Every item is tied to the session
    that leased it: its result goes to that session only, with the next request for that session
    (or on its own when the worker holds no other item of it: `home`), and the sessions' items
    share the worker's time equally, whatever their items cost (`Hand`).  An idle worker (nothing
    in hand, nothing to deliver) sends a waiting request to every job (a `Poll`), which a job may
    hold until it has work; so does a busy one while a session that gave it items lately has none
    in hand (a job at its generation barrier while a rogue keeps the worker busy), so that the job
    gets its turn back as soon as it has work (`wait_for_due`: before another's item, briefly)."""

    def __init__(self, session: zenoh.Session, ns: str, worker_id: str, prepare, stop: threading.Event,
                 watch: NoJobWatch, threads: int = 1, job_key: bytes | None = None):
        self.session, self.ns, self.worker_id, self.prepare, self.stop, self.watch = \
            session, ns, worker_id, prepare, stop, watch
        self.hand = Hand()
        self.held: OrderedDict[tuple, Result] = OrderedDict()  # (job, session) -> a result not yet delivered
        self.done = 0
        self.sleep = 0.005  # the idle worker's back-off
        self.jobs = JobLog()
        self.sessions = Sessions()
        self.blobs = BlobCache()
        self.creds = Credentials(declare=lambda job, cred: session.liveliness().declare_token(
            keys.identity_token(ns, job, cred.id, cred.alive_tag(job))), job_key=job_key)
        self.keyed = job_key is not None
        self.poll: Poll | None = None  # the waiting request to every job in flight
        self.turn_due, self.turn_wait = 0.0, 0.0  # when a busy worker may poll again, and the back-off
        self.kernel = Kernel(threads)
        self.ready = None  # (Prepared, its start) of the next item: prepared and started while the one before computed

    def run(self, max_items: int | None = None) -> int:
        """Serve until `stop` is set or `max_items` items are done; returns the items done."""
        while not self.stop.is_set() and (max_items is None or self.done < max_items):
            self.take_polled()
            if self.hand:
                self.compute_next()
            else:
                self.idle()
        if self.held and not self.stop.is_set():
            self.deliver_held()
        return self.done

    def take_polled(self) -> None:
        """Keep the items the poll in flight has brought so far."""
        if self.poll is None:
            return
        if self.hand.add(self.poll.drain()):
            self.turn_wait = 0.0
        self.hand.met(self.creds.take_met())
        if self.poll.done:
            self.poll = None

    def new_poll(self) -> Poll:
        req = Request(self.worker_id, wait=True, auth=self.creds.proofs(), keyed=self.keyed)
        return Poll(self.session, self.ns, req.encode(), self.watch, self.sessions, self.creds)

    def idle(self) -> None:
        """Nothing in hand: deliver the held results (answered at once, with whatever comes back),
        else wait on a poll for the first item, else back off."""
        if self.held:
            self.home()
            if self.hand:
                return
        if self.poll is None:
            self.poll = self.new_poll()
        self.hand.add(self.poll.drain(block=True))
        self.hand.met(self.creds.take_met())
        if self.hand:
            self.sleep = 0.005
            return
        self.back_off()

    def back_off(self) -> None:
        """The poll is over and brought nothing: sleep as its answers ask, within bounds."""
        poll, self.poll = self.poll, None
        self.jobs.idle()
        retry = min(poll.retry, default=None)
        quick = time.monotonic() - poll.sent < QUICK_POLL_S  # no job held it: "no work" at once
        backoff = min(max(self.sleep, 0.005) * 2, MAX_IDLE_SLEEP_S)
        if retry is None:
            self.sleep = backoff
        elif quick:  # answered at once (no job waited for work): never a busy loop
            self.sleep = min(max(retry / 1000.0, backoff), MAX_IDLE_SLEEP_S)
        else:
            self.sleep = min(retry / 1000.0, MAX_IDLE_SLEEP_S)
        self.stop.wait(self.sleep)

    def take_turn(self) -> None:
        """Busy: poll every job again, without waiting for it, when a session is due its turn."""
        now = time.monotonic()
        if self.poll is None and now >= self.turn_due and self.hand.starved():
            self.poll = self.new_poll()
            self.turn_wait = min(max(self.turn_wait * 2, 0.005), MAX_IDLE_SLEEP_S)  # reset when it brings an item
            self.turn_due = now + self.turn_wait

    def wait_for_due(self) -> None:
        """Before serving a session, wait up to GRACE_S for one that had less of the worker and
        gave items lately (`Hand.awaited`): a job between generations gets its turn back at once
        rather than after a rogue's costly item.  The wait is charged to the session waited for,
        so that none can make the worker wait longer than its share."""
        if self.hand.awaited() is None:
            return
        self.home()  # its result held here may be what it waits for (the end of its generation)
        pair = self.hand.awaited()
        if pair is None:
            return
        clock = self.hand.clock
        t0 = clock()
        if self.poll is None:
            self.poll = self.new_poll()
        while self.poll is not None and not self.hand.holds(pair) and clock() - t0 < GRACE_S \
                and not self.stop.is_set():
            time.sleep(WAIT_STEP_S)
            self.take_polled()
        self.hand.charge(pair[1], clock() - t0)

    def compute_next(self) -> None:
        """Take the next item (started already, or start it now), ask its session for the one
        after; while it computes, take the session's answer and prepare and start the item to
        come (decode it, rebuild its genomes, fetch its blobs, queue its pieces behind this
        one's); then hold the item's result."""
        item, sid = self.take()
        clock = self.hand.clock
        t0, ahead = clock(), 0.0
        pending, carried = self.ask_next(item, sid)
        p, started = self.started(item)
        answer = self.collect(pending, item.job, sid)
        self.hand.add(answer[0])
        nxt = self.hand.peek()
        if nxt is not None and self.ready is None:
            t1 = clock()
            q = self.prepare_one(nxt[0])
            self.ready = (q, self.kernel.start(q))
            ahead = clock() - t1
            self.hand.charge(nxt[1], ahead)  # its preparation (a blob fetched from its job) is its session's time
        res = self.result(p, started, item, sid)
        took = clock() - t0 - ahead  # its turn: the answer awaited, the compute
        self.hand.charge(sid, max(took, REFUSED_S) if res.kind == "error" else took)
        self.finish(item, sid, answer, carried, res)

    def prepare_one(self, item: Item) -> Prepared:
        return prepare_item(self.prepare, item, lambda d, job=item.job: self.blobs.get(self.session, self.ns, job, d))

    def started(self, item: Item):
        """(Prepared, start) of `item`: ahead of time, or now (an item started ahead whose turn
        has not come keeps its place, its pieces computing, until it has)."""
        got = self.ready
        if got is not None and got[0].item is item:
            self.ready = None
            return got
        p = self.prepare_one(item)
        return p, self.kernel.start(p)

    def take(self) -> tuple[Item, str | None]:
        """The next item in turn; the results of sessions whose items ran out go home first."""
        self.take_turn()
        self.wait_for_due()
        item, sid = self.hand.pop()
        self.jobs.serving(item.job)
        self.home(keep=(item.job, sid))
        return item, sid

    def ask_next(self, item: Item, sid: str | None) -> tuple:
        """Ask the item's session for its next item, handing in the session's previous result:
        (the query, the result it carries)."""
        carried = self.held.pop((item.job, sid), None)
        req = Request(self.worker_id, carried, auth=self.creds.proofs(item.job, sid), to=sid, keyed=self.keyed)
        return query(self.session, keys.job_work(self.ns, item.job), req.encode(), DELIVER_TIMEOUT_S,
                     everyone=True), carried

    def result(self, p: Prepared, started, item: Item, sid: str | None) -> Result:
        """The item's result.  Over its time budget: the job is told (and every held result
        delivered), then OverBudget is raised for a fresh process to take over."""
        try:
            return self.kernel.result(p, started)
        except OverBudget as over:
            self.deliver(over.args[0], item.job, sid)
            self.deliver_held()
            raise

    def finish(self, item: Item, sid: str | None, answer, carried: Result | None, res: Result) -> None:
        """If the session did not answer, deliver the result it was handed again; hold the
        item's result."""
        if carried is not None and not answer[2]:
            self.hand.add(self.deliver(carried, item.job, sid)[0])
        self.done += res.kind != "error"
        if (item.job, sid) not in self.hand.dead:
            self.held[(item.job, sid)] = res

    def collect(self, pending, job: str, to: str | None):
        """The answers of the query `pending` to the session `to` of `job` (see _collect)."""
        return _collect(pending, keys.job_work(self.ns, job), to, self.watch, self.sessions, self.creds)

    def home(self, keep=None) -> None:
        """Deliver the held results whose session has no item left in hand (but `keep`)."""
        for k in list(self.held):
            if k != keep and not self.hand.holds(k):
                self.hand.add(self.deliver(self.held.pop(k), *k)[0])

    def deliver_held(self) -> None:
        """Deliver every held result (the worker is leaving)."""
        for k in list(self.held):
            self.deliver(self.held.pop(k), *k)

    def deliver(self, result: Result, job: str, to: str | None):
        """Send a result to the session `to` of `job` that leased its item, with retries; returns
        what that session answered with ((item, session) pairs, no-work answers, answers)."""
        clock = self.hand.clock
        t0 = clock()
        try:
            return self._deliver(result, job, to)
        finally:
            self.hand.charge(to, clock() - t0)  # the wait for its answer is its session's time

    def _deliver(self, result: Result, job: str, to: str | None):
        for attempt in range(DELIVER_TRIES):
            payload = Request(self.worker_id, result, auth=self.creds.proofs(job, to), to=to, keyed=self.keyed).encode()
            answer = ask(self.session, keys.job_work(self.ns, job), payload, DELIVER_TIMEOUT_S, to, self.watch,
                         self.sessions, self.creds)
            if answer[2]:
                return answer
            log.warning("job %s did not answer (try %d of %d)", job, attempt + 1, DELIVER_TRIES)
            if self.stop.wait(0.2 * 2 ** attempt):
                return [], [], 0
        self.gone(job, to)
        return [], [], 0

    def gone(self, job: str, to: str | None) -> None:
        """The session `to` of `job` did not answer any try (a job that has ended or died): its
        other items in hand and results held are dropped rather than computed and delivered in
        vain, one by one (were it alive, it requeues them when their leases run out)."""
        items = self.hand.drop((job, to))
        held = self.held.pop((job, to), None) is not None
        if items or held:
            log.warning("job %s is gone (no answer to %d tries): dropped its %d items in hand%s", job, DELIVER_TRIES,
                        items, " and a result held" if held else "")
