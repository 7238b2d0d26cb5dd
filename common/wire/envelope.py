"""The pool's messages: envelopes that carry an opaque payload between a job and a worker.

    Request  worker -> job   "give me the next item", with the previous item's Result if any
    Item     job -> worker   a unit of work: job, item id, batch, lease token, payload kind, body
    NoWork   job -> worker   nothing to hand out now; ask again after retry_ms

The pool (coordinator/pool, worker/loop.py) knows only these; what a body holds is the business
of its kind (common/wire/tmaze.py for the T-maze).  Each message has its encoder and decoder;
decoding validates every field and raises ProtocolError with the reason.
"""
from __future__ import annotations

from dataclasses import dataclass

from .codec import VERSION, ProtocolError, chunk, count, framed, get, pack

__all__ = ["VERSION", "ProtocolError", "Item", "Result", "Request", "NoWork", "decode_reply"]

LEASE_BYTES = 16  # an unguessable token per lease: only its holder can answer for it
MAX_ITEM_ID = 2**62
MAX_ERROR = 2000  # characters of an error text kept
MAX_WORK = 10**15  # agent-steps one result may report
MAX_ELAPSED_S = 86_400.0  # what a worker may say it spent (display only)


@dataclass
class Item:
    job: str
    item: int
    batch: int  # the job's batch (a GA generation, a sweep's batch number)
    lease: bytes  # the lease token; the result must carry it back
    kind: str  # what the body is ("ga", "episodes")
    body: bytes

    def encode(self) -> bytes:
        return pack({"v": VERSION, "t": "item", "job": self.job, "item": int(self.item), "batch": int(self.batch),
                     "lease": bytes(self.lease), "kind": self.kind, "body": bytes(self.body)})

    @classmethod
    def decode(cls, data: bytes) -> "Item":
        return cls._from(framed(data, ("item",)))

    @classmethod
    def _from(cls, obj: dict) -> "Item":
        lease = get(obj, "lease", bytes)
        if len(lease) != LEASE_BYTES:
            raise ProtocolError(f"lease token must be {LEASE_BYTES} bytes")
        return cls(job=chunk(obj, "job", "job id"), item=count(obj, "item", MAX_ITEM_ID),
                   batch=count(obj, "batch", MAX_ITEM_ID), lease=lease, kind=_kind(obj),
                   body=get(obj, "body", bytes))


@dataclass
class Result:
    """The answer to an Item: kind "ok" with the body of its payload's result, or "error" with
    why it could not be computed.  `work` counts agent-steps; `elapsed_s` is for display."""

    job: str
    item: int
    batch: int
    lease: bytes
    kind: str  # "ok" or "error"
    work: int = 0
    elapsed_s: float = 0.0
    body: bytes = b""
    error: str = ""

    def to_obj(self) -> dict:
        return {"job": self.job, "item": int(self.item), "batch": int(self.batch), "lease": bytes(self.lease),
                "kind": self.kind, "work": int(self.work), "elapsed_s": float(self.elapsed_s),
                "body": bytes(self.body), "error": str(self.error)[:MAX_ERROR]}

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
        lease = get(obj, "lease", bytes, "result")
        if len(lease) != LEASE_BYTES:
            raise ProtocolError(f"lease token must be {LEASE_BYTES} bytes")
        return cls(job=get(obj, "job", str, "result"), item=count(obj, "item", MAX_ITEM_ID, "result"),
                   batch=count(obj, "batch", MAX_ITEM_ID, "result"), lease=lease, kind=kind,
                   work=count(obj, "work", MAX_WORK, "result"), elapsed_s=elapsed,
                   body=get(obj, "body", bytes, "result"), error=get(obj, "error", str, "result")[:MAX_ERROR])


@dataclass
class Request:
    """Worker -> job.  `wait`: the job may hold the request until it has work (an idle
    worker's long poll); otherwise it answers at once, with an item or NoWork."""

    worker: str
    result: Result | None = None
    wait: bool = False

    def encode(self) -> bytes:
        return pack({"v": VERSION, "t": "req", "worker": self.worker, "wait": bool(self.wait),
                     "result": None if self.result is None else self.result.to_obj()})

    @classmethod
    def decode(cls, data: bytes) -> "Request":
        obj = framed(data, ("req",))
        worker = get(obj, "worker", str)
        if not 1 <= len(worker) <= 200:
            raise ProtocolError("worker id must be 1..200 characters")
        wait = obj.get("wait", False)
        if not isinstance(wait, bool):
            raise ProtocolError("field 'wait' must be a boolean")
        raw = obj.get("result")
        return cls(worker=worker, result=None if raw is None else Result.from_obj(raw), wait=wait)


@dataclass
class NoWork:
    """Job -> worker: nothing to hand out now; ask again after `retry_ms`."""

    job: str
    retry_ms: int = 20
    accepted: bool = True  # whether the result sent with the request was used

    def encode(self) -> bytes:
        return pack({"v": VERSION, "t": "none", "job": self.job, "retry_ms": int(self.retry_ms),
                     "accepted": bool(self.accepted)})

    @classmethod
    def decode(cls, data: bytes) -> "NoWork":
        return cls._from(framed(data, ("none",)))

    @classmethod
    def _from(cls, obj: dict) -> "NoWork":
        accepted = obj.get("accepted", True)
        if not isinstance(accepted, bool):
            raise ProtocolError("field 'accepted' must be a boolean")
        return cls(job=chunk(obj, "job", "job id"), retry_ms=count(obj, "retry_ms", 60_000), accepted=accepted)


def decode_reply(data: bytes) -> Item | NoWork:
    """A job's reply to a Request: an Item or NoWork."""
    obj = framed(data, ("item", "none"))
    return Item._from(obj) if obj["t"] == "item" else NoWork._from(obj)


def _kind(obj: dict) -> str:
    kind = get(obj, "kind", str)
    if not 1 <= len(kind) <= 32:
        raise ProtocolError("payload kind must be 1..32 characters")
    return kind

