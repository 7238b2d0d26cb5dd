"""Issue 27: a run goes back to the first generation a liar changed.

An identity past its probation is checked only at `recheck`, so a lie of it may pass and its
generation close.  When the pool later finds it out, the run computes again every result of it
that no trusted computation confirmed, oldest first, and at the first that differs goes back to
that generation.  The invariant: the run's files at its end are those of a run nobody lied to,
byte for byte, whenever the liar was found out before the end.

These drive GARun in process with a client that plays the pool: it computes every batch here and
then falsifies one range of the chosen generations as a liar "x" past its probation would, naming
it unverified, as the pool does for results nothing confirmed."""
from pathlib import Path

import numpy as np

from coordinator.ga.run import GARun, Writer
from coordinator.inprocess import pool_client
from coordinator.pool.client import PoolClient
from coordinator.spec import RunSpec

SETTINGS = {"name": "rb", "seed": 3, "population": 24, "elites": 3, "generations": 8}


class LyingPool(PoolClient):
    """Computes every batch in process; in generations `lie_in` the range 4..9 is the liar's and
    its best task-1 score is lowered by 50 (a value the score allows); the liar is found out once
    generation `found_at` has been submitted."""

    def __init__(self, lie_in=(), found_at=None, name="x"):
        super().__init__(None, pool_client().evaluator)
        self.lie_in, self.found_at, self.name = set(lie_in), found_at, name
        self.found = False
        self.generation = 0

    def submit(self, work, stream, critical=None, **kw):
        sub = super().submit(work, stream, critical=critical, **kw)
        self.generation = work.generation
        if self.found_at is not None and work.generation >= self.found_at:
            self.found = True
        unverified = {}
        if not self.found:
            unverified[self.name] = [(4, 6)]
            if work.generation in self.lie_in:
                s = sub.results["scores"]
                k = 4 + int(np.argmax(s[4:10, 0]))
                s[k, 0] -= 50
                s[k, 3] -= 50
        sub.batch.unverified = unverified
        return sub

    def liars(self):
        return {self.name} if self.found else set()


def to_the_end(r: GARun, client: PoolClient, writer: Writer) -> None:
    """Drive `r` to its last generation on `client`, its files written, its directory let go."""
    try:
        while not r.done:
            r.submit(client)
            r.finish(1)
        r.checkpoint()
        writer.flush()
    finally:
        writer.close()
        r.rd.unlock()


def run_through(tmp: Path, client: PoolClient) -> tuple[Path, GARun]:
    writer = Writer()
    r = GARun.create(tmp, RunSpec().with_flat(SETTINGS), writer)
    to_the_end(r, client, writer)
    return r.rd.path, r


def files(run_dir: Path) -> dict[str, bytes]:
    out = {p.name: p.read_bytes() for p in (run_dir / "best").glob("*.npz")}
    out["history.csv"] = (run_dir / "history.csv").read_bytes()
    out["checkpoint.npz"] = (run_dir / "checkpoint.npz").read_bytes()
    return out


def assert_same_files(a: Path, b: Path) -> None:
    mine, theirs = files(a), files(b)
    assert mine.keys() == theirs.keys()
    for name in mine:
        assert mine[name] == theirs[name], name


def test_a_lie_found_out_later_sends_the_run_back_and_its_files_end_as_an_honest_run(tmp_path):
    honest, _ = run_through(tmp_path / "honest", LyingPool())
    lied, r = run_through(tmp_path / "lied", LyingPool(lie_in=(3, 4), found_at=6))
    assert r.rollbacks == 1
    back = [e for e in _events(lied) if e["event"] == "rolled_back"]
    assert [(e["generation"], e["worker"]) for e in back] == [(3, "x")]  # the first generation it changed
    assert_same_files(honest, lied)


def test_a_liar_found_out_whose_ledger_results_are_true_sends_nothing_back(tmp_path):
    """Its other results are computed again and agree: nothing is rewound."""
    honest, _ = run_through(tmp_path / "honest", LyingPool())
    _, r = run_through(tmp_path / "found", LyingPool(found_at=5))
    assert r.rollbacks == 0 and not r.ledger
    assert (honest / "history.csv").read_bytes() == (r.rd.path / "history.csv").read_bytes()


def test_without_the_liar_found_out_the_lie_stays_this_is_what_recheck_bounds(tmp_path):
    """The limit, stated: a lie of an identity past its probation that is never found out stays
    (each is found with probability `recheck`)."""
    honest, _ = run_through(tmp_path / "honest", LyingPool())
    _, r = run_through(tmp_path / "lied", LyingPool(lie_in=(3,)))
    assert r.rollbacks == 0
    assert (honest / "history.csv").read_bytes() != (r.rd.path / "history.csv").read_bytes()


def test_a_crash_between_a_lie_and_its_discovery_loses_nothing_the_resume_goes_back(tmp_path):
    """Issue 36: the ledger is kept beside the checkpoint.  A lie of `x#1` is taken in generation
    3 and not found out; the coordinator dies after generation 5 (nothing of it is left but its
    files, as after kill -9: its lock goes with it).  The run is resumed; the same worker comes
    back under a new identity of its name (`x#2`) and is found out in generation 6: the resumed
    run goes back to generation 3, and its files end as those of a run nobody lied to."""
    from coordinator.ga.ledger import LEDGER_FILE
    from coordinator.ga.rundir import RunDir

    honest, _ = run_through(tmp_path / "honest", LyingPool())
    spec = RunSpec().with_flat(SETTINGS)
    writer = Writer()
    r = GARun.create(tmp_path / "lied", spec, writer)
    pool = LyingPool(lie_in=(3,), name="x#1")
    while r.state.generation <= 5:
        r.submit(pool)
        r.finish(1)
    r.checkpoint()
    writer.flush()
    writer.close()
    r.rd.unlock()  # the process is gone
    path = r.rd.path
    assert (path / LEDGER_FILE).exists()
    writer = Writer()
    again = GARun.resume(RunDir.open(path), writer)
    assert sorted(again.ledger) == [1, 2, 3, 4, 5]  # what those generations took unconfirmed, back from disk
    to_the_end(again, LyingPool(found_at=6, name="x#2"), writer)
    assert again.rollbacks == 1
    back = [e for e in _events(path) if e["event"] == "rolled_back"]
    assert [(e["generation"], e["worker"]) for e in back] == [(3, "x#1")]  # the first generation it changed
    assert_same_files(honest, path)


def test_a_ledger_that_is_not_the_runs_is_refused_at_a_resume(tmp_path):
    """A torn or foreign ledger.npz stops the resume with one line that says what to do; nothing
    of the run directory changes."""
    import pytest

    from coordinator.ga.ledger import LEDGER_FILE
    from coordinator.ga.rundir import RunDir, RunDirError

    path, _ = run_through(tmp_path / "run", LyingPool())
    for bad in (b"not a ledger", (path / "checkpoint.npz").read_bytes()):
        (path / LEDGER_FILE).write_bytes(bad)
        before = {p.name: p.read_bytes() for p in path.iterdir() if p.is_file()}
        with pytest.raises(RunDirError, match="ledger"):
            GARun.resume(RunDir.open(path), Writer())
        assert {p.name: p.read_bytes() for p in path.iterdir() if p.is_file()} == before


def _events(run_dir: Path) -> list[dict]:
    import json

    return [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
