"""Shared pieces of every message: msgpack framing with bounds, typed field access, arrays as
raw little-endian bytes.  Decoding raises ProtocolError with the reason and nothing else."""
from __future__ import annotations

import hashlib

import msgpack
import numpy as np

from .keys import check_chunk

VERSION = 2
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # one message on the wire
MAX_MAP_KEYS = 64  # keys of any map in a message
MAX_TEXT = 1_000_000  # characters of any text field (a maze file, an error)


class ProtocolError(ValueError):
    """A message that cannot be accepted, with the reason."""


def pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: bytes, what: str = "message", max_array: int = MAX_MAP_KEYS) -> dict:
    """A msgpack map of bounded size (a huge map, list or string is refused before it is built)."""
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"{what} of {len(data)} bytes is larger than {MAX_MESSAGE_BYTES}")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, max_map_len=MAX_MAP_KEYS,
                              max_array_len=max_array, max_str_len=MAX_TEXT, max_bin_len=MAX_MESSAGE_BYTES,
                              max_ext_len=0)
    except Exception as exc:  # msgpack raises several types for garbage, truncation and limits
        raise ProtocolError(f"not a valid msgpack {what} ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what} is not a map")
    return obj


def framed(data: bytes, types: tuple[str, ...], max_array: int = MAX_MAP_KEYS) -> dict:
    """A top-level message: a map with our version `v` and one of the expected types `t`."""
    obj = unpack(data, max_array=max_array)
    v = obj.get("v")
    if type(v) is not int or v != VERSION:
        raise ProtocolError(f"unsupported message version {v!r} (this side speaks {VERSION})")
    if obj.get("t") not in types:
        raise ProtocolError(f"unexpected message type {obj.get('t')!r} (expected {' or '.join(types)})")
    return obj


def get(obj: dict, key: str, typ, what: str = "message"):
    """Field `key` of type `typ`; an int is accepted for a float, a bool never for a number."""
    if key not in obj:
        raise ProtocolError(f"{what} lacks field {key!r}")
    val = obj[key]
    if typ is float and type(val) is int:
        val = float(val)
    if not isinstance(val, typ) or (typ in (int, float) and isinstance(val, bool)):
        raise ProtocolError(f"field {key!r} has type {type(val).__name__}, expected {getattr(typ, '__name__', typ)}")
    return val


def count(obj: dict, key: str, limit: int, what: str = "message") -> int:
    n = get(obj, key, int, what)
    if not 0 <= n <= limit:
        raise ProtocolError(f"field {key!r} = {n} is outside 0..{limit}")
    return n


def array(obj: dict, key: str, dtype, shape: tuple, finite: bool = False, lo=None, hi=None) -> np.ndarray:
    """A bin field as an array of `dtype` and `shape`, checked for finiteness and bounds."""
    raw = get(obj, key, bytes)
    dt = np.dtype(dtype).newbyteorder("<")
    n = 1
    for s in shape:
        n *= int(s)
    if len(raw) != n * dt.itemsize:
        raise ProtocolError(f"field {key!r} holds {len(raw)} bytes, expected {n * dt.itemsize} "
                            f"({'x'.join(map(str, shape))} {np.dtype(dtype).name})")
    arr = np.frombuffer(raw, dtype=dt).astype(np.dtype(dtype), copy=True).reshape(shape)
    if finite and not np.isfinite(arr).all():
        raise ProtocolError(f"field {key!r} holds a NaN or an infinity")
    if arr.size and ((lo is not None and arr.min() < lo) or (hi is not None and arr.max() > hi)):
        raise ProtocolError(f"field {key!r} holds a value outside {lo}..{hi}")
    return arr




def digest(data: bytes) -> bytes:
    """The name of `data` as a blob: its sha256."""
    return hashlib.sha256(data).digest()


def to_bytes(arr, dtype) -> bytes:
    return np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def chunk(obj: dict, key: str, what: str) -> str:
    """A text field that must be one key chunk (job ids)."""
    val = get(obj, key, str)
    try:
        return check_chunk(val, what)
    except ValueError as exc:
        raise ProtocolError(str(exc)) from None
