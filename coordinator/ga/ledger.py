"""A run's ledger (GARun.audit, coordinator/ga/run.py): what each closed generation took from
identities the job did not start that no trusted computation confirmed.  It is kept beside the
checkpoint (RUN_DIR/ledger.npz, written just before it), so that it survives a crash: after a
resume, a liar found out still sends the run back to the first generation it changed.

A resumed job gives every worker a new identity, so the ledger's identities are matched by the
name a worker claims (`suspects`): a worker's name survives a resume, its identity's number does
not.  A name is anyone's to claim, so a match only means computing some ranges again: it never
changes a result.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .ga import GAState
from .rundir import RunDirError, atomic_write

LEDGER_FILE = "ledger.npz"


@dataclass
class Unverified:
    """What a closed generation took from identities the job did not start that no trusted
    computation confirmed: the generation (to compute it again), each identity's ranges, and
    the scores each range gave (by its start)."""

    state: GAState
    ranges: dict[str, list[tuple[int, int]]]
    scores: dict[int, np.ndarray]


def claimed(identity: str) -> str:
    """The name an identity's worker gave (`{name}#{number}`)."""
    return identity.rsplit("#", 1)[0]


def suspects(ranges: dict, liars: set[str]) -> list[str]:
    """The identities of `ranges` that are liars, or claimed a liar's name."""
    names = {claimed(w) for w in liars}
    return sorted(w for w in ranges if w in liars or claimed(w) in names)


def save(path: Path, ledger: dict[int, Unverified], spec_hash: str) -> None:
    arrays = {"spec_hash": np.array(spec_hash), "generations": np.array(sorted(ledger), dtype=np.int64)}
    for g, e in ledger.items():
        st = e.state
        if st.given is not None:
            arrays[f"g{g}_given"] = st.given
        else:
            arrays[f"g{g}_parents"], arrays[f"g{g}_parent_rows"] = st.parents, st.parent_rows
        arrays[f"g{g}_scale"] = np.float64(st.scale)
        arrays[f"g{g}_ranges"] = np.array(json.dumps({w: [[int(s), int(c)] for s, c in r] for w, r in e.ranges.items()}))
        starts = sorted(e.scores)
        arrays[f"g{g}_starts"] = np.array(starts, dtype=np.int64)
        arrays[f"g{g}_counts"] = np.array([len(e.scores[s]) for s in starts], dtype=np.int64)
        arrays[f"g{g}_scores"] = (np.concatenate([e.scores[s] for s in starts]) if starts
                                  else np.zeros((0, 4), dtype=np.int32))
    atomic_write(Path(path), lambda fh: np.savez(fh, **arrays))


def load(path: Path, spec_hash: str) -> dict[int, Unverified]:
    """The ledger kept at `path` ({} if there is none; a resume keeps its generations before the
    checkpoint's).  RunDirError if it is not this run's or not a ledger."""
    path = Path(path)
    if not path.exists():
        return {}
    out = {}
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["spec_hash"]) != spec_hash:
                raise RunDirError(f"{path} is another run's ledger (its spec differs); refusing to resume")
            for g in (int(g) for g in z["generations"]):
                if f"g{g}_given" in z.files:
                    state = GAState(g, given=np.array(z[f"g{g}_given"], dtype=np.float64))
                else:
                    state = GAState(g, parents=np.array(z[f"g{g}_parents"], dtype=np.float64),
                                    parent_rows=np.array(z[f"g{g}_parent_rows"]), scale=float(z[f"g{g}_scale"]))
                ranges = {w: [(int(s), int(c)) for s, c in r] for w, r in json.loads(str(z[f"g{g}_ranges"])).items()}
                scores, at = {}, 0
                flat = np.array(z[f"g{g}_scores"], dtype=np.int32)
                for s, c in zip((int(s) for s in z[f"g{g}_starts"]), (int(c) for c in z[f"g{g}_counts"])):
                    scores[s], at = flat[at:at + c], at + c
                out[g] = Unverified(state, ranges, scores)
    except RunDirError:
        raise
    except Exception as exc:  # a torn or foreign file: zipfile, numpy, JSON and key errors alike
        raise RunDirError(f"{path} is corrupt or not a ledger: {type(exc).__name__}: {exc}; delete it to resume "
                          "without it (a liar found out after the resume then cannot send the run back past it)") from None
    return out
