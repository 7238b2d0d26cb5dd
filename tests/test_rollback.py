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

    def __init__(self, lie_in=(), found_at=None):
        super().__init__(None, pool_client().evaluator)
        self.lie_in, self.found_at = set(lie_in), found_at
        self.found = False
        self.generation = 0

    def submit(self, work, stream, critical=None, **kw):
        sub = super().submit(work, stream, critical=critical, **kw)
        self.generation = work.generation
        if self.found_at is not None and work.generation >= self.found_at:
            self.found = True
        unverified = {}
        if not self.found:
            unverified["x"] = [(4, 6)]
            if work.generation in self.lie_in:
                s = sub.results["scores"]
                k = 4 + int(np.argmax(s[4:10, 0]))
                s[k, 0] -= 50
                s[k, 3] -= 50
        sub.batch.unverified = unverified
        return sub

    def liars(self):
        return {"x"} if self.found else set()


def run_through(tmp: Path, client: PoolClient) -> tuple[Path, GARun]:
    spec = RunSpec().with_flat(SETTINGS)
    writer = Writer()
    r = GARun.create(tmp, spec, writer)
    try:
        while not r.done:
            r.submit(client)
            r.finish(1)
        r.checkpoint()
        writer.flush()
    finally:
        writer.close()
        r.rd.unlock()
    return r.rd.path, r


def files(run_dir: Path) -> dict[str, bytes]:
    out = {p.name: p.read_bytes() for p in (run_dir / "best").glob("*.npz")}
    out["history.csv"] = (run_dir / "history.csv").read_bytes()
    out["checkpoint.npz"] = (run_dir / "checkpoint.npz").read_bytes()
    return out


def test_a_lie_found_out_later_sends_the_run_back_and_its_files_end_as_an_honest_run(tmp_path):
    honest, _ = run_through(tmp_path / "honest", LyingPool())
    lied, r = run_through(tmp_path / "lied", LyingPool(lie_in=(3, 4), found_at=6))
    assert r.rollbacks == 1
    back = [e for e in _events(lied) if e["event"] == "rolled_back"]
    assert [(e["generation"], e["worker"]) for e in back] == [(3, "x")]  # the first generation it changed
    mine, theirs = files(honest), files(lied)
    assert mine.keys() == theirs.keys()
    for name in mine:
        assert mine[name] == theirs[name], name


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


def _events(run_dir: Path) -> list[dict]:
    import json

    return [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
