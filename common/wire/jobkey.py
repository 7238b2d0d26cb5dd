"""A job's worker key: 32 random bytes, written as 64 hex digits on one line in a file readable
by its user only (RUN_DIR/worker.key, made when a run, a study or a sweep starts).  A worker
given the file (`worker --key FILE`) proves it to the job without sending it (envelope.py,
`member_mac`), is trusted like the job's own workers, and serves only the jobs that prove it
back.  Whoever can read the file can do the same: keep it to your own machines."""
from __future__ import annotations

import os
import secrets
from pathlib import Path

from .envelope import JOB_KEY_BYTES

KEY_FILE = "worker.key"


class KeyFileError(ValueError):
    """A key file that cannot be read or does not hold a key: the message says why."""


def read_key(path) -> bytes:
    """The key in `path`, or KeyFileError."""
    try:
        text = Path(path).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"cannot read the worker key {path}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != JOB_KEY_BYTES:
        raise KeyFileError(f"{path} does not hold a worker key ({2 * JOB_KEY_BYTES} hex digits on one line)")
    return key


def key_file_error(path) -> str | None:
    """Why `path` is not a key file, or None (a settings field's check)."""
    try:
        read_key(path)
    except KeyFileError as exc:
        return str(exc)
    return None


def key_at(path) -> bytes:
    """The key in `path`, made there first (mode 0600) if the file does not exist."""
    path = Path(path)
    if not path.exists():
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(secrets.token_bytes(JOB_KEY_BYTES).hex() + "\n")  # a secret, never seeded
    return read_key(path)
