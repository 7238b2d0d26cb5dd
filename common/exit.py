"""Leaving a command-line process without the interpreter's shutdown.

Zenoh's native threads can still be running when Python finalizes; a thread that then touches
the interpreter is ended by a forced unwind, which the native code cannot pass, and the process
aborts ("FATAL: exception not rethrown", exit code 134) after its work was done: about one run
in twelve here.  A command's entry point therefore flushes what it wrote and ends the process
directly, once every file is closed and every session is shut.
"""
from __future__ import annotations

import logging
import os
import sys


def exit_now(code: int | None) -> None:
    """Flush stdout, stderr and the logs, then end the process with `code` (None: 0)."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(0 if code is None else int(code))


def entry_point(main, command: str):
    """The console-script entry of `command`: `main()`, then exit_now with what it returns."""
    def entry() -> None:
        exit_now(main())

    entry.__doc__ = f"The `{command}` command: main(), then out without the interpreter's shutdown (common/exit.py)."
    return entry
