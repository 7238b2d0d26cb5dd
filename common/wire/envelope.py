"""The pool's messages: envelopes that carry an opaque payload between a job and a worker.

    Request  worker -> job   "give me the next item", with the previous item's Result if any
    Item     job -> worker   a unit of work: job, item id, batch, lease token, payload kind, body
    NoWork   job -> worker   nothing to hand out now; ask again after retry_ms

Identities are the job's to give, not the worker's to claim: on a worker's first request a job
answers with a Credential (an identity number and a secret key); every later request carries, for
each job it knows, a Proof (that number, a counter that only grows, and an HMAC of both under the
key), so no one who lacks the key can act under the identity, and a request seen on the network
cannot be replayed.

Several Zenoh sessions may answer on one job's key (a rogue in the job's place, or one that
invents jobs).  A worker tells them apart by the session that sent each reply, keeps its identity
with each session apart (a Proof names its session in `to`), and addresses every request that
carries a result, or asks a session for the next item, to one session (`Request.to`); a job
ignores a request addressed to another session and a proof naming another session.

The pool (coordinator/pool, worker/loop.py) knows only these; what a body holds is the business
of its kind (common/wire/tmaze.py for the T-maze).  Each message has its encoder and decoder;
decoding validates every field and raises ProtocolError with the reason.
"""
from __future__ import annotations

import hashlib
import hmac
import json
from dataclasses import dataclass, field

from .codec import VERSION, ProtocolError, chunk, count, framed, get, pack

__all__ = ["VERSION", "ProtocolError", "Item", "Result", "Request", "NoWork", "Credential", "Proof",
           "decode_reply"]

LEASE_BYTES = 16  # an unguessable token per lease: only its holder can answer for it
MAX_ITEM_ID = 2**62
MAX_ERROR = 2000  # characters of an error text kept
MAX_AGENT_STEPS = 10**15  # agent-steps one result may report
MAX_ELAPSED_S = 86_400.0  # what a worker may say it spent (display only)
KEY_BYTES = 16  # an identity's secret key, issued by the job
MAC_BYTES = 16  # a Proof's HMAC-SHA256, cut to this
MAX_PROOFS = 32  # proofs one request may carry (one per job the worker knows)
MAX_COUNTER = 2**62
MAX_SESSION = 32  # hex digits of a Zenoh session id (16 bytes)
JOB_KEY_BYTES = 32  # a job's worker key (RUN_DIR/worker.key): whoever holds it is a member of the job


def _optional_mac(obj: dict, key: str, name: str, what: str) -> "bytes | None":
    return None if obj.get(key) is None else _sized(obj, key, MAC_BYTES, name, what)


def _sized(obj: dict, key: str, size: int, name: str, what: str = "message") -> bytes:
    """Field `key` as bytes of exactly `size` bytes; `name` says what it is in the error."""
    val = get(obj, key, bytes, what)
    if len(val) != size:
        raise ProtocolError(f"{name} must be {size} bytes")
    return val


def session_id(obj: dict, key: str, what: str = "message") -> "str | None":
    """An optional field naming a Zenoh session: its id as zenoh prints it (lowercase hex), or nil."""
    val = obj.get(key)
    if val is None:
        return None
    if not isinstance(val, str) or not 1 <= len(val) <= MAX_SESSION or val.strip("0123456789abcdef"):
        raise ProtocolError(f"{what} field {key!r} must be a session id (1..{MAX_SESSION} lowercase hex digits) or nil")
    return val


@dataclass
class Credential:
    """Job -> worker, in the reply to a request that carried no valid proof for this job: the
    identity the job gives the worker (`id`) and its secret `key`, known to the job and to the
    one who asked only (a reply goes to its querier alone)."""

    id: int
    key: bytes

    def to_obj(self) -> dict:
        return {"id": int(self.id), "key": bytes(self.key)}

    def alive_tag(self, job: str) -> str:
        """The last chunk of this identity's liveliness token for `job` (keys.identity_token): a MAC
        under its key, so that no one without the key can declare or withdraw it."""
        return alive_tag(self.key, job, self.id)

    @classmethod
    def from_obj(cls, obj) -> "Credential":
        if not isinstance(obj, dict):
            raise ProtocolError("credential is not a map")
        key = _sized(obj, "key", KEY_BYTES, "credential key", "credential")
        return cls(count(obj, "id", MAX_ITEM_ID, "credential"), key)


def alive_tag(key: bytes, job: str, ident: int) -> str:
    """An identity's liveliness tag for `job` (hex, 32 digits): HMAC-SHA256 under its key."""
    return hmac.new(bytes(key), f"alive\0{job}\0{int(ident)}".encode(), hashlib.sha256).hexdigest()[:32]


LOCAL_IDENTITIES_ENV = "TMAZE_LOCAL_IDENTITIES"  # a job's identities for the workers it starts itself


@dataclass(frozen=True)
class LocalIdentity:
    """Job -> a worker process it starts itself, at its start, in its environment (never on the
    network): the identity `cred` of `job` at the Zenoh session `session`.  The job trusts the
    results sent under it (docs/DEPLOY.md, threat model)."""

    job: str
    session: str
    cred: Credential

    @staticmethod
    def encode_all(identities: list["LocalIdentity"]) -> str:
        return json.dumps([{"job": i.job, "session": i.session, "id": i.cred.id, "key": i.cred.key.hex()}
                           for i in identities])

    @staticmethod
    def decode_all(text: str) -> list["LocalIdentity"]:
        """The identities of LOCAL_IDENTITIES_ENV's value; ProtocolError if it is not one."""
        try:
            raw = json.loads(text)
            if not isinstance(raw, list) or not all(isinstance(r, dict) for r in raw):
                raise ValueError("not a list of maps")
            out = []
            for r in raw:
                session = session_id(r, "session", "local identity")
                if session is None:
                    raise ValueError("an identity without its session")
                cred = Credential.from_obj({"id": r.get("id"), "key": bytes.fromhex(str(r.get("key")))})
                out.append(LocalIdentity(chunk(r, "job", "job id"), session, cred))
        except (ValueError, TypeError) as exc:  # json and hex errors, shapes (ProtocolError is a ValueError)
            raise ProtocolError(f"{LOCAL_IDENTITIES_ENV} is not a list of identities: {exc}") from None
        return out


def proof_mac(key: bytes, job: str, ident: int, n: int) -> bytes:
    """The HMAC a Proof carries: it binds the job, the identity and the counter to the key."""
    return hmac.new(bytes(key), f"{job}\0{int(ident)}\0{int(n)}".encode(), hashlib.sha256).digest()[:MAC_BYTES]


def member_mac(job_key: bytes, job: str, ident: int, session: str | None, side: str) -> bytes:
    """What proves the job's worker key without sending it, for identity `ident` of `job` at
    `session`: the worker's proof (`side` "member", in its Proof) and the job's answer ("ack", in
    its replies).  Bound to one identity of one session, neither is of use to anyone else."""
    text = f"{side}\0{job}\0{int(ident)}\0{session or ''}".encode()
    return hmac.new(bytes(job_key), text, hashlib.sha256).digest()[:MAC_BYTES]


@dataclass
class Proof:
    """Worker -> job, in every request after the first: "I am identity `id` of `job`", with a
    counter `n` larger than in any earlier request to that job and the HMAC of the three under the
    identity's key.  `to` names the Zenoh session that gave the identity (nil: whichever answers
    for `job`), so that a worker can hold identities of several sessions answering for one job
    id.  A job checks the one proof that names it (and its session, or none) and ignores the
    others."""

    job: str
    id: int
    n: int
    mac: bytes
    to: str | None = None
    member: bytes | None = None  # a worker holding the job's key: member_mac(key, job, id, to, "member")

    @classmethod
    def make(cls, job: str, cred: Credential, n: int, to: str | None = None, job_key: bytes | None = None) -> "Proof":
        member = None if job_key is None else member_mac(job_key, job, cred.id, to, "member")
        return cls(job, cred.id, n, proof_mac(cred.key, job, cred.id, n), to, member)

    def valid(self, key: bytes) -> bool:
        return hmac.compare_digest(proof_mac(key, self.job, self.id, self.n), self.mac)

    def to_obj(self) -> dict:
        obj = {"job": self.job, "id": int(self.id), "n": int(self.n), "mac": bytes(self.mac), "to": self.to}
        if self.member is not None:  # a field added later: a proof without it is the bytes it always was
            obj["member"] = bytes(self.member)
        return obj

    @classmethod
    def from_obj(cls, obj) -> "Proof":
        if not isinstance(obj, dict):
            raise ProtocolError("proof is not a map")
        mac = _sized(obj, "mac", MAC_BYTES, "proof mac", "proof")
        return cls(chunk(obj, "job", "job id"), count(obj, "id", MAX_ITEM_ID, "proof"),
                   count(obj, "n", MAX_COUNTER, "proof"), mac, session_id(obj, "to", "proof"),
                   _optional_mac(obj, "member", "proof member mac", "proof"))


def _credential(obj: dict) -> "Credential | None":
    raw = obj.get("auth")
    return None if raw is None else Credential.from_obj(raw)


@dataclass
class Item:
    job: str
    item: int
    batch: int  # the job's batch (a GA generation, a sweep's batch number)
    lease: bytes  # the lease token; the result must carry it back
    kind: str  # what the body is ("ga", "episodes")
    body: bytes
    auth: Credential | None = None  # the identity the job gives the asker (first contact only)
    ack: bytes | None = None  # to a member of the job (it proved the job's key): member_mac(key, job, id, session, "ack")

    def encode(self) -> bytes:
        obj = {"v": VERSION, "t": "item", "job": self.job, "item": int(self.item), "batch": int(self.batch),
               "lease": bytes(self.lease), "kind": self.kind, "body": bytes(self.body),
               "auth": None if self.auth is None else self.auth.to_obj()}
        if self.ack is not None:
            obj["ack"] = bytes(self.ack)
        return pack(obj)

    @classmethod
    def decode(cls, data: bytes) -> "Item":
        return cls._from(framed(data, ("item",)))

    @classmethod
    def _from(cls, obj: dict) -> "Item":
        lease = _sized(obj, "lease", LEASE_BYTES, "lease token")
        return cls(job=chunk(obj, "job", "job id"), item=count(obj, "item", MAX_ITEM_ID),
                   batch=count(obj, "batch", MAX_ITEM_ID), lease=lease, kind=_kind(obj),
                   body=get(obj, "body", bytes), auth=_credential(obj), ack=_optional_mac(obj, "ack", "ack", "item"))


@dataclass
class Result:
    """The answer to an Item: kind "ok" with the body of its payload's result, or "error" with
    why it could not be computed.  `agent_steps` counts what it cost (wire `work`, kept so that
    older and newer peers read each other): the agent-steps of its episodes; `simulated` those
    the worker computed (fewer where episodes shared a prefix; 0: not told) and `elapsed_s` are
    for display."""

    job: str
    item: int
    batch: int
    lease: bytes
    kind: str  # "ok" or "error"
    agent_steps: int = 0  # wire `work`
    elapsed_s: float = 0.0
    body: bytes = b""
    error: str = ""
    simulated: int = 0

    def to_obj(self) -> dict:
        obj = {"job": self.job, "item": int(self.item), "batch": int(self.batch), "lease": bytes(self.lease),
               "kind": self.kind, "work": int(self.agent_steps), "elapsed_s": float(self.elapsed_s),
               "body": bytes(self.body), "error": str(self.error)[:MAX_ERROR]}
        if self.simulated:  # a field added later: a result without it is the bytes it always was
            obj["simulated"] = int(self.simulated)
        return obj

    @classmethod
    def from_obj(cls, obj) -> "Result":
        if not isinstance(obj, dict):
            raise ProtocolError("result is not a map")
        kind = get(obj, "kind", str, "result")
        if kind not in ("ok", "error"):
            raise ProtocolError(f"unknown result kind {kind!r}")
        elapsed = get(obj, "elapsed_s", float, "result")
        if not 0.0 <= elapsed <= MAX_ELAPSED_S:  # also refuses NaN
            raise ProtocolError(f"result elapsed_s {elapsed!r} outside 0..{MAX_ELAPSED_S:g}")
        lease = _sized(obj, "lease", LEASE_BYTES, "lease token", "result")
        return cls(job=get(obj, "job", str, "result"), item=count(obj, "item", MAX_ITEM_ID, "result"),
                   batch=count(obj, "batch", MAX_ITEM_ID, "result"), lease=lease, kind=kind,
                   agent_steps=count(obj, "work", MAX_AGENT_STEPS, "result"), elapsed_s=elapsed,
                   body=get(obj, "body", bytes, "result"), error=get(obj, "error", str, "result")[:MAX_ERROR],
                   simulated=count(obj, "simulated", MAX_AGENT_STEPS, "result") if "simulated" in obj else 0)


@dataclass
class Request:
    """Worker -> job.  `wait`: the job may hold the request until it has work (an idle
    worker's long poll); otherwise it answers at once, with an item or NoWork.  `to`: the Zenoh
    session the request is for (the one that leased the result's item, or whose next item is
    asked for); every other session on the key ignores it.  Nil: any job may answer (the idle
    poll)."""

    worker: str  # a name for logs and the status; what counts is the identity its proof shows
    result: Result | None = None
    wait: bool = False
    auth: list = field(default_factory=list)  # Proofs, one per job the worker has an identity of
    to: str | None = None
    keyed: bool = False  # the worker holds a job key: no item until a job's proof of it holds (Proof.member)

    def encode(self) -> bytes:
        obj = {"v": VERSION, "t": "req", "worker": self.worker, "wait": bool(self.wait),
               "result": None if self.result is None else self.result.to_obj(),
               "auth": [p.to_obj() for p in self.auth], "to": self.to}
        if self.keyed:
            obj["keyed"] = True
        return pack(obj)

    def proof(self, job: str, session: str | None = None) -> "Proof | None":
        """The proof this request carries for `job` (at `session`: one naming that session or none)."""
        return next((p for p in self.auth if p.job == job and (p.to is None or p.to == session)), None)

    def for_session(self, session: str) -> bool:
        """Whether the session `session` is to answer: the request names it, or none."""
        return self.to is None or self.to == session

    @classmethod
    def decode(cls, data: bytes) -> "Request":
        obj = framed(data, ("req",))
        worker = get(obj, "worker", str)
        if not 1 <= len(worker) <= 200:
            raise ProtocolError("worker id must be 1..200 characters")
        wait = obj.get("wait", False)
        if not isinstance(wait, bool):
            raise ProtocolError("field 'wait' must be a boolean")
        keyed = obj.get("keyed", False)
        if not isinstance(keyed, bool):
            raise ProtocolError("field 'keyed' must be a boolean")
        raw = obj.get("result")
        auth = obj.get("auth", [])
        if not isinstance(auth, list) or len(auth) > MAX_PROOFS:
            raise ProtocolError(f"field 'auth' must be a list of at most {MAX_PROOFS} proofs")
        return cls(worker=worker, result=None if raw is None else Result.from_obj(raw), wait=wait,
                   auth=[Proof.from_obj(p) for p in auth], to=session_id(obj, "to", "request"), keyed=keyed)


@dataclass
class NoWork:
    """Job -> worker: nothing to hand out now; ask again after `retry_ms`."""

    job: str
    retry_ms: int = 20
    accepted: bool = True  # whether the result sent with the request was used
    auth: Credential | None = None  # the identity the job gives the asker (first contact only)
    ack: bytes | None = None  # as Item.ack

    def encode(self) -> bytes:
        obj = {"v": VERSION, "t": "none", "job": self.job, "retry_ms": int(self.retry_ms),
               "accepted": bool(self.accepted), "auth": None if self.auth is None else self.auth.to_obj()}
        if self.ack is not None:
            obj["ack"] = bytes(self.ack)
        return pack(obj)

    @classmethod
    def decode(cls, data: bytes) -> "NoWork":
        return cls._from(framed(data, ("none",)))

    @classmethod
    def _from(cls, obj: dict) -> "NoWork":
        accepted = obj.get("accepted", True)
        if not isinstance(accepted, bool):
            raise ProtocolError("field 'accepted' must be a boolean")
        return cls(job=chunk(obj, "job", "job id"), retry_ms=count(obj, "retry_ms", 60_000), accepted=accepted,
                   auth=_credential(obj), ack=_optional_mac(obj, "ack", "ack", "reply"))


def decode_reply(data: bytes) -> Item | NoWork:
    """A job's reply to a Request: an Item or NoWork."""
    obj = framed(data, ("item", "none"))
    return Item._from(obj) if obj["t"] == "item" else NoWork._from(obj)


def _kind(obj: dict) -> str:
    kind = get(obj, "kind", str)
    if not 1 <= len(kind) <= 32:
        raise ProtocolError("payload kind must be 1..32 characters")
    return kind

