"""Every Zenoh key expression of the system, in one place (docs/PROTOCOL.md lists them).

    {ns}/job/{job}/work     queryable of one job (a GA run or a sweep); workers query it for
                            the next item, sending the previous item's result with the query
    {ns}/job/*/work         what an idle worker queries: every job with work can answer
    {ns}/job/{job}/status   queryable of one job's status (read-only; `coordinator status`)
    {ns}/job/{job}/blob/{d} one job's blobs, each named by the hex sha256 d of its content
                            (a generation's parents); workers fetch what their cache lacks
    {ns}/job/*/status       what `coordinator status` queries: every job answers
    {ns}/worker/{worker}    a worker's liveliness token, watched by every job (it counts the
                            workers alive; a name anyone may declare, so it requeues nothing)
    {ns}/alive/{job}/{id}/{tag}  the liveliness token of identity `id` of one job, declared by the
                            worker holding it; `tag` is a MAC under the identity's key, so only its
                            holder (and the job) can make it: when it goes, so do its leases
"""
from __future__ import annotations

import re

DEFAULT_NS = "tmaze"
DIGEST_BYTES = 32  # sha256: the name of a blob (a key's last chunk, in hex), and of genomes to check
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")


def check_chunk(value: str, what: str) -> str:
    """A single key chunk: letters, digits, '_', '.', '-' (no '/', '*', '$', '?', '#')."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_', '.' or '-' only")
    return value


def check_ns(ns: str) -> str:
    parts = ns.split("/")
    for p in parts:
        check_chunk(p, "namespace part")
    return ns


def job_work(ns: str, job: str) -> str:
    return f"{ns}/job/{job}/work"


def any_work(ns: str) -> str:
    return f"{ns}/job/*/work"


def job_status(ns: str, job: str) -> str:
    return f"{ns}/job/{job}/status"


def job_blob(ns: str, job: str, digest_hex: str) -> str:
    return f"{ns}/job/{job}/blob/{digest_hex}"


def job_blobs(ns: str, job: str) -> str:
    return f"{ns}/job/{job}/blob/*"


def blob_of(key: str) -> bytes | None:
    """The digest a blob key names (the last chunk, DIGEST_BYTES in hex), or None."""
    last = str(key).rsplit("/", 1)[-1]
    if len(last) != 2 * DIGEST_BYTES:
        return None
    try:
        return bytes.fromhex(last)
    except ValueError:
        return None


def any_status(ns: str) -> str:
    return f"{ns}/job/*/status"


def worker_token(ns: str, worker: str) -> str:
    return f"{ns}/worker/{worker}"


def workers(ns: str) -> str:
    return f"{ns}/worker/*"


def identity_token(ns: str, job: str, ident: int, tag: str) -> str:
    return f"{ns}/alive/{job}/{int(ident)}/{tag}"


def identity_tokens(ns: str, job: str) -> str:
    return f"{ns}/alive/{job}/*/*"


def identity_of(ns: str, job: str, key) -> tuple[int, str] | None:
    """(identity number, tag) of one job's identity token, or None if the key is not one."""
    key = str(key)
    prefix = f"{ns}/alive/{job}/"
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix):].split("/")
    if len(parts) != 2 or not parts[0].isdigit() or not re.fullmatch(r"[0-9a-f]{32}", parts[1]):
        return None
    return int(parts[0]), parts[1]


def _chunk_between(key, prefix: str, suffix: str = "") -> str | None:
    """The one non-empty chunk of `key` between `prefix` and `suffix`, or None."""
    key = str(key)
    if not (key.startswith(prefix) and key.endswith(suffix)):
        return None
    rest = key[len(prefix):len(key) - len(suffix)]
    return rest if rest and "/" not in rest else None


def worker_of(ns: str, key: str) -> str | None:
    """The worker id of a liveliness key, or None if the key is not a worker token."""
    return _chunk_between(key, f"{ns}/worker/")


def job_of(ns: str, key: str) -> str | None:
    """The job id of a work key, or None."""
    return _chunk_between(key, f"{ns}/job/", "/work")
