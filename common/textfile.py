"""Reading a user's text file (a maze, a TOML settings file) with one line for every way it fails."""
from __future__ import annotations

from pathlib import Path


def read_text(path: str | Path, what: str, error: type[Exception]) -> str:
    """The UTF-8 text of `path` (a `what`, e.g. "maze file"), or `error` with one line: the file
    cannot be read, is not text, or its name holds a NUL."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} {p}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{what} {p} is not a text file") from None
    except ValueError:  # a NUL in the name (found by Hypothesis)
        raise error(f"{what} name {str(path)!r} holds a NUL character") from None
