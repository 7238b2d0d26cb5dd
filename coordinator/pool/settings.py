"""The pool's settings (flags, or keys of a run's TOML file): the local workers, the time of an
item and how the results of workers the job did not start are checked.  A job's chunk policy is built from them
(`queue.ItemPolicy.of`).  Nothing here changes results."""
from __future__ import annotations

import os
from dataclasses import dataclass

from common.ops import MAX_PROCESSES
from common.settings import check, setting
from common.wire.jobkey import key_file_error

# items one coordinator serves per second, with room to spare (docs/PERFORMANCE.md: about 2,500)
ITEMS_PER_S = 2000.0


@dataclass(frozen=True)
class PoolSettings:
    """The local side of the pool (flags, or keys of a run's TOML file)."""

    workers: int = setting(-1, "local worker cores (-1: every core; 0: none, wait for external ones)",
                           lo=-1, hi=MAX_PROCESSES)
    worker_threads: int = setting(0, "compute threads per local worker process, each item shared among them "
                                  "(0: one process for all the local cores)", lo=0, hi=MAX_PROCESSES)
    item_seconds: float = setting(0.25, "compute time wanted per work item, in seconds (longer in pools of more "
                                  f"than item_seconds x {ITEMS_PER_S:.0f} workers)", lo=0.001, hi=600.0)
    recheck: float = setting(0.03, "fraction of the results of a worker this job did not start, past its probation, "
                             "computed again by the job itself (its own workers or the coordinator) to catch "
                             "false ones (besides the generation's elites it computed)",
                             lo=0.0, hi=1.0)
    key: str | None = setting(None, "the job's worker key file (default: worker.key in the run's, study's or "
                              "sweep's directory, made at its start): workers given it (`worker --key FILE`) are "
                              "trusted as the job's own", check=key_file_error)
    probation: int = setting(200, "results of an identity this job did not start that are all computed again by the "
                             "job itself (its own workers or the coordinator) before it is trusted to be checked "
                             "only at `recheck`", lo=0, hi=1_000_000)

    def __post_init__(self):
        check(self)

    def local_workers(self) -> int:
        """The cores the job's own workers compute on."""
        return (os.cpu_count() or 1) if self.workers < 0 else self.workers

    def local_layout(self) -> tuple[int, int]:
        """(processes, threads per process) of the job's own workers: (0, 0) for none."""
        n = self.local_workers()
        if n == 0:
            return 0, 0
        threads = n if self.worker_threads == 0 else min(n, self.worker_threads)
        return -(-n // threads), threads
