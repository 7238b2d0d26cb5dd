"""Every message between coordinator and workers: msgpack maps with a version, each message
type with its encoder and decoder.  Decoding validates everything (types, sizes, finiteness,
ranges) and raises ProtocolError with the reason; nothing malformed gets further.

Arrays travel as raw little-endian bytes of a fixed dtype per field (genomes: float64).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import msgpack
import numpy as np

from .evaluate import ModelParams
from .genome import GENOME_LEN
from .keys import check_chunk

VERSION = 1
MAX_GENOMES = 100_000
MAX_EPISODES = 10_000_000


class ProtocolError(ValueError):
    """A message that cannot be accepted, with the reason."""


# --------------------------------------------------------------------------- helpers

def _pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _unpack(data: bytes, expect: tuple[str, ...]) -> dict:
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage and truncation
        raise ProtocolError(f"not a msgpack message ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise ProtocolError("message is not a map")
    if obj.get("v") != VERSION:
        raise ProtocolError(f"unsupported message version {obj.get('v')!r} (this side speaks {VERSION})")
    if obj.get("t") not in expect:
        raise ProtocolError(f"unexpected message type {obj.get('t')!r} (expected {' or '.join(expect)})")
    return obj


def _get(obj: dict, key: str, typ, what: str = "message"):
    if key not in obj:
        raise ProtocolError(f"{what} lacks field {key!r}")
    val = obj[key]
    if typ is float and isinstance(val, int) and not isinstance(val, bool):
        val = float(val)
    if not isinstance(val, typ) or (typ is int and isinstance(val, bool)):
        raise ProtocolError(f"field {key!r} has type {type(val).__name__}, expected {getattr(typ, '__name__', typ)}")
    return val


def _array(obj: dict, key: str, dtype, shape: tuple, finite: bool = False) -> np.ndarray:
    raw = _get(obj, key, bytes)
    dt = np.dtype(dtype).newbyteorder("<")
    count = int(np.prod(shape))
    if len(raw) != count * dt.itemsize:
        raise ProtocolError(f"field {key!r} holds {len(raw)} bytes, expected {count * dt.itemsize} "
                            f"({'x'.join(map(str, shape))} {np.dtype(dtype).name})")
    arr = np.frombuffer(raw, dtype=dt).astype(np.dtype(dtype), copy=True).reshape(shape)
    if finite and not np.isfinite(arr).all():
        raise ProtocolError(f"field {key!r} holds a NaN or an infinity")
    return arr


def _bytes(arr: np.ndarray, dtype) -> bytes:
    return np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def _count(obj: dict, key: str, limit: int) -> int:
    n = _get(obj, key, int)
    if not 0 <= n <= limit:
        raise ProtocolError(f"field {key!r} = {n} is outside 0..{limit}")
    return n


def _params(obj: dict) -> ModelParams:
    raw = _get(obj, "params", dict)
    names = {f.name: f.type for f in fields(ModelParams)}
    unknown = set(raw) - set(names)
    if unknown:
        raise ProtocolError(f"unknown model parameters {sorted(unknown)}")
    vals = {}
    for k, v in raw.items():
        if k in ("beta", "mu"):
            vals[k] = _get(raw, k, float)
        else:
            vals[k] = _get(raw, k, int)
    try:
        return ModelParams(**vals)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"bad model parameters: {exc}") from None


def _params_dict(p: ModelParams) -> dict:
    return {f.name: getattr(p, f.name) for f in fields(ModelParams)}


# --------------------------------------------------------------------------- messages

@dataclass
class WorkItem:
    """A unit of work: either a GA chunk (kind "ga": score genomes on the arrangements) or a
    batch of episodes (kind "episodes": run each episode, return its outcome)."""

    job: str
    item: int
    kind: str
    genomes: np.ndarray  # (n, 360) float64
    params: ModelParams = field(default_factory=ModelParams)
    maze: str | None = None  # maze file text, None for the default maze
    generation: int = 0  # ga: the generation these genomes belong to
    arrangements: dict | None = None  # ga: {"task1": (k,), "task2": (k,), "task3": (k, 2)}
    genome_index: np.ndarray | None = None  # episodes: (E,) index into genomes
    left: np.ndarray | None = None  # episodes: (E,) Position of token L, 0 absent
    right: np.ndarray | None = None
    x0: np.ndarray | None = None  # episodes: (E, 12) initial inputs

    def encode(self) -> bytes:
        g = np.asarray(self.genomes, dtype=np.float64)
        msg = {"v": VERSION, "t": "item", "job": self.job, "item": int(self.item), "kind": self.kind,
               "n": int(g.shape[0]), "genomes": _bytes(g, np.float64),
               "params": _params_dict(self.params), "maze": self.maze}
        if self.kind == "ga":
            a = self.arrangements
            msg.update(gen=int(self.generation), k1=len(a["task1"]), k2=len(a["task2"]), k3=len(a["task3"]),
                       task1=_bytes(a["task1"], np.int16), task2=_bytes(a["task2"], np.int16),
                       task3=_bytes(a["task3"], np.int16))
        else:
            msg.update(e=int(len(self.genome_index)), gi=_bytes(self.genome_index, np.int32),
                       left=_bytes(self.left, np.int16), right=_bytes(self.right, np.int16),
                       x0=_bytes(self.x0, np.float64))
        return _pack(msg)

    @classmethod
    def decode(cls, data: bytes) -> "WorkItem":
        obj = _unpack(data, ("item",))
        kind = _get(obj, "kind", str)
        if kind not in ("ga", "episodes"):
            raise ProtocolError(f"unknown work kind {kind!r}")
        n = _count(obj, "n", MAX_GENOMES)
        genomes = _array(obj, "genomes", np.float64, (n, GENOME_LEN), finite=True)
        maze = obj.get("maze")
        if maze is not None and not isinstance(maze, str):
            raise ProtocolError("field 'maze' must be text or nil")
        job = _get(obj, "job", str)
        try:
            check_chunk(job, "job id")
        except ValueError as exc:
            raise ProtocolError(str(exc)) from None
        item = cls(job=job, item=_get(obj, "item", int), kind=kind, genomes=genomes,
                   params=_params(obj), maze=maze)
        if kind == "ga":
            item.generation = _get(obj, "gen", int)
            k1, k2, k3 = (_count(obj, k, 10_000) for k in ("k1", "k2", "k3"))
            item.arrangements = {"task1": _array(obj, "task1", np.int16, (k1,)).astype(np.int64),
                                 "task2": _array(obj, "task2", np.int16, (k2,)).astype(np.int64),
                                 "task3": _array(obj, "task3", np.int16, (k3, 2)).astype(np.int64)}
            for key, a in item.arrangements.items():
                if a.size and (a.min() < 1 or a.max() > 1000):
                    raise ProtocolError(f"arrangement {key} holds a Position outside 1..1000")
        else:
            e = _count(obj, "e", MAX_EPISODES)
            item.genome_index = _array(obj, "gi", np.int32, (e,)).astype(np.int64)
            item.left = _array(obj, "left", np.int16, (e,)).astype(np.int64)
            item.right = _array(obj, "right", np.int16, (e,)).astype(np.int64)
            item.x0 = _array(obj, "x0", np.float64, (e, 12), finite=True)
            if e and (item.genome_index.min() < 0 or item.genome_index.max() >= n):
                raise ProtocolError("episode genome index outside the item's genomes")
            if e and (min(item.left.min(), item.right.min()) < 0):
                raise ProtocolError("negative token Position")
        return item


@dataclass
class WorkResult:
    """The answer to a WorkItem: per-genome scores (ga), per-episode outcomes (episodes), or
    why the item could not be computed (error)."""

    job: str
    item: int
    kind: str
    agent_steps: int
    elapsed_s: float
    generation: int = 0
    scores: np.ndarray | None = None  # ga: (n, 4) int64 task1, task2, task3, total
    judgment: np.ndarray | None = None  # episodes: (E,) 0 none, 1 left, 2 right
    steps: np.ndarray | None = None
    crashes: np.ndarray | None = None
    perceived: np.ndarray | None = None  # bit 0 token L, bit 1 token R
    error: str | None = None  # error: what went wrong

    def to_obj(self) -> dict:
        msg = {"job": self.job, "item": int(self.item), "kind": self.kind,
               "agent_steps": int(self.agent_steps), "elapsed_s": float(self.elapsed_s)}
        if self.kind == "ga":
            msg.update(gen=int(self.generation), n=int(len(self.scores)), scores=_bytes(self.scores, np.int64))
        elif self.kind == "error":
            msg.update(error=str(self.error)[:2000])
        else:
            msg.update(e=int(len(self.judgment)), judgment=_bytes(self.judgment, np.int8),
                       steps=_bytes(self.steps, np.int32), crashes=_bytes(self.crashes, np.int32),
                       perceived=_bytes(self.perceived, np.int8))
        return msg

    @classmethod
    def from_obj(cls, obj) -> "WorkResult":
        if not isinstance(obj, dict):
            raise ProtocolError("result is not a map")
        kind = _get(obj, "kind", str, "result")
        if kind not in ("ga", "episodes", "error"):
            raise ProtocolError(f"unknown result kind {kind!r}")
        steps = _get(obj, "agent_steps", int, "result")
        elapsed = _get(obj, "elapsed_s", float, "result")
        if steps < 0 or not np.isfinite(elapsed) or elapsed < 0:
            raise ProtocolError("result has negative or non-finite counters")
        res = cls(job=_get(obj, "job", str, "result"), item=_get(obj, "item", int, "result"), kind=kind,
                  agent_steps=steps, elapsed_s=elapsed)
        if kind == "error":
            res.error = _get(obj, "error", str, "result")[:2000]
        elif kind == "ga":
            res.generation = _get(obj, "gen", int, "result")
            n = _count(obj, "n", MAX_GENOMES)
            res.scores = _array(obj, "scores", np.int64, (n, 4))
            if n and not (res.scores[:, 3] == res.scores[:, :3].sum(axis=1)).all():
                raise ProtocolError("result scores: total is not task1 + task2 + task3")
        else:
            e = _count(obj, "e", MAX_EPISODES)
            res.judgment = _array(obj, "judgment", np.int8, (e,))
            res.steps = _array(obj, "steps", np.int32, (e,))
            res.crashes = _array(obj, "crashes", np.int32, (e,))
            res.perceived = _array(obj, "perceived", np.int8, (e,))
            if e and (res.judgment.min() < 0 or res.judgment.max() > 2):
                raise ProtocolError("result judgment outside 0..2")
            if e and (res.steps.min() < 0 or res.crashes.min() < 0 or res.perceived.min() < 0
                      or res.perceived.max() > 3):
                raise ProtocolError("result episode counters out of range")
        return res


@dataclass
class WorkRequest:
    """Worker -> job: "give me the next item", carrying the previous item's result if any.
    `wait`: the job may hold the request until it has work (an idle worker's long poll);
    otherwise it answers at once, with an item or NoWork."""

    worker: str
    result: WorkResult | None = None
    wait: bool = False

    def encode(self) -> bytes:
        return _pack({"v": VERSION, "t": "req", "worker": self.worker, "wait": bool(self.wait),
                      "result": None if self.result is None else self.result.to_obj()})

    @classmethod
    def decode(cls, data: bytes) -> "WorkRequest":
        obj = _unpack(data, ("req",))
        worker = _get(obj, "worker", str)
        if not worker or len(worker) > 200:
            raise ProtocolError("worker id must be 1..200 characters")
        raw = obj.get("result")
        wait = obj.get("wait", False)
        if not isinstance(wait, bool):
            raise ProtocolError("field 'wait' must be a boolean")
        return cls(worker=worker, result=None if raw is None else WorkResult.from_obj(raw), wait=wait)


@dataclass
class NoWork:
    """Job -> worker: nothing to hand out now; ask again after `retry_ms`."""

    job: str
    retry_ms: int = 20
    accepted: bool = True  # whether the result sent with the request was used

    def encode(self) -> bytes:
        return _pack({"v": VERSION, "t": "none", "job": self.job, "retry_ms": int(self.retry_ms),
                      "accepted": bool(self.accepted)})

    @classmethod
    def decode(cls, data: bytes) -> "NoWork":
        obj = _unpack(data, ("none",))
        retry = _get(obj, "retry_ms", int)
        if not 0 <= retry <= 60_000:
            raise ProtocolError(f"retry_ms {retry} outside 0..60000")
        accepted = obj.get("accepted", True)
        if not isinstance(accepted, bool):
            raise ProtocolError("field 'accepted' must be a boolean")
        return cls(job=_get(obj, "job", str), retry_ms=retry, accepted=accepted)


def decode_reply(data: bytes) -> WorkItem | NoWork:
    """A job's reply to a WorkRequest: an item or NoWork."""
    obj = _unpack(data, ("item", "none"))
    return WorkItem.decode(data) if obj["t"] == "item" else NoWork.decode(data)
