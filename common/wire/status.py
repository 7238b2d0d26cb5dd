"""The status of a job, as it answers `coordinator status` on `{ns}/job/{job}/status`.

Read-only and free of genomes: what the job is, how far it has got, how fast the pool computes
for it, and, per worker that has delivered a result it accepted, what that worker has done; the
identities that only asked are a count (`other_workers`), so made-up ids do not grow the status.  Like every message,
a msgpack map with the protocol version; decoding validates every field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from .codec import VERSION, ProtocolError, chunk, count, framed, get, pack

MAX_WORKERS = 10_000  # worker rows in one status
MAX_OTHERS = 2**62  # identities counted in `other_workers` (absent in an older job's status: 0)


def _num(obj: dict, key: str, what: str, lo: float = 0.0, hi: float = 1e18) -> float:
    v = get(obj, key, float, what)
    if not lo <= v <= hi:  # also refuses NaN
        raise ProtocolError(f"{what} field {key!r} = {v!r} is outside {lo:g}..{hi:g}")
    return v


@dataclass
class WorkerStatus:
    id: str
    host: str
    items: int = 0  # results accepted from it
    agent_steps: int = 0
    rate: float = 0.0  # agent-steps/s over the last minute
    last_seen_s: float = 0.0  # seconds since its last request
    errors: int = 0  # items it could not compute
    leases: int = 0  # items it holds now

    @classmethod
    def from_obj(cls, obj) -> "WorkerStatus":
        if not isinstance(obj, dict):
            raise ProtocolError("worker status is not a map")
        w = "worker status"
        wid, host = get(obj, "id", str, w), get(obj, "host", str, w)
        if not 1 <= len(wid) <= 200 or len(host) > 200:
            raise ProtocolError("worker id or host too long")
        return cls(wid, host, count(obj, "items", 2**62, w), count(obj, "agent_steps", 2**62, w),
                   _num(obj, "rate", w), _num(obj, "last_seen_s", w), count(obj, "errors", 2**62, w),
                   count(obj, "leases", 2**62, w))


@dataclass
class JobStatus:
    job: str
    kind: str  # "run", "study" or "sweep"
    name: str  # run name, study name or the sweep's genomes
    seed: int | None
    done: int  # progress, in `unit`s
    total: int
    unit: str  # "generation", "run", "episode"
    items_done: int
    in_flight: int
    queued: int  # units not yet handed out
    requeued: int
    rate: float  # agent-steps/s over the last minute
    eta_s: float | None
    uptime_s: float
    workers: list[WorkerStatus] = field(default_factory=list)  # the workers that delivered
    other_workers: int = 0  # identities the job gave that have delivered nothing (asked only)

    def to_obj(self) -> dict:
        d = asdict(self)
        d["workers"] = [asdict(w) for w in self.workers]
        return d

    def encode(self) -> bytes:
        return pack({"v": VERSION, "t": "status", **self.to_obj()})

    @classmethod
    def decode(cls, data: bytes) -> "JobStatus":
        obj = framed(data, ("status",), max_array=MAX_WORKERS)
        w = "status"
        kind = get(obj, "kind", str, w)
        if kind not in ("run", "study", "sweep"):
            raise ProtocolError(f"unknown job kind {kind!r}")
        name, unit = get(obj, "name", str, w), get(obj, "unit", str, w)
        if len(name) > 200 or len(unit) > 32:
            raise ProtocolError("status name or unit too long")
        seed = obj.get("seed")
        if seed is not None and (type(seed) is not int or seed < 0):
            raise ProtocolError("field 'seed' must be a non-negative integer or nil")
        eta = obj.get("eta_s")
        eta = None if eta is None else _num(obj, "eta_s", w)
        workers = get(obj, "workers", list, w)
        if len(workers) > MAX_WORKERS:
            raise ProtocolError("too many worker rows")
        return cls(chunk(obj, "job", "job id"), kind, name, seed, count(obj, "done", 2**62, w),
                   count(obj, "total", 2**62, w), unit, count(obj, "items_done", 2**62, w),
                   count(obj, "in_flight", 2**62, w), count(obj, "queued", 2**62, w),
                   count(obj, "requeued", 2**62, w), _num(obj, "rate", w), eta, _num(obj, "uptime_s", w),
                   [WorkerStatus.from_obj(x) for x in workers],
                   count(obj, "other_workers", MAX_OTHERS, w) if "other_workers" in obj else 0)
