"""One lying worker among three (issue 20, item 5; issue 27): it asks before the honest workers,
computes its items, then returns false scores: all maximal, zero, noisy, inverted, or a lie
inside the rules (the best task-1 score of an item lowered by 50, a value the score allows) on
1 item in 50 or 1 in 10, from its first items or from generation 10.  No worker here is one the
job started, so every result of an identity's probation is verified by the job itself (the
coordinator), and each generation's elites are computed by it; the liar is quarantined, named
in the summary and events.jsonl, and the run's history is byte-identical to an honest run's.
One more liar lies inside the rules on every item from generation 6, past a probation of 5: only
`recheck` of its ranges is verified then, and when it is found out the run goes back to the first
generation it changed (tests/test_rollback.py shows that step alone).

Run as a script (`python tests/test_liar_matrix.py PORT MODE LOG`) this file is the liar."""
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from helpers import reference_run  # noqa: E402

RUN = ["--name", "lm", "--seed", "25", "--population", "120", "--generations", "20"]
INSIDE = {"inside-50": (50, 1), "inside-10": (10, 1), "inside-50-from-10": (50, 10), "inside-10-from-10": (10, 10),
          "past-probation": (1, 6)}  # (lie on 1 item in this many, from this generation)
CRASH_FROM = 6  # mode "crash": hidden lies from this generation until the coordinator is killed, then "max"
ELITES = 10  # the runs' (the default)
MODES = ["max", "zero", "noisy", "inverted", *INSIDE]
# past its probation (5 results here) only `recheck` of the liar's ranges is verified: a lie may pass
# and its generation close; the liar is found out later and the run goes back to the first it changed
FLAGS = {"past-probation": ["--probation", "5", "--recheck", "0.3"]}


def lie(mode: str, scores: np.ndarray, k: int, lo: np.ndarray, hi: np.ndarray, rng) -> np.ndarray | None:
    """The false scores of the liar's k-th item (counted from its first item of the mode's first
    generation; None: this one it returns true)."""
    s = scores.copy()
    if mode in INSIDE:
        every, first = INSIDE[mode]
        j = int(np.argmax(s[:, 0]))
        # from the first items: its second (not the very first); from a later generation: its first
        # item, so that the case does not hang on how many items the liar gets before the run ends
        # (issue 39; a job's first answer is an identity, no item, so a liar gets fewer than before)
        if k % every != (1 if first == 1 else 0) or s[j, 0] - 50 < lo[0]:
            return None
        s[j, 0] -= 50
    elif mode == "hidden":  # the worst genome of an item of more genomes than elites: never one of them
        j = int(np.argmin(s[:, 3]))
        if len(s) <= ELITES or s[j, 0] - 50 < lo[0]:
            return None
        s[j, 0] -= 50
    elif mode == "max":
        s[:, :3] = hi
    elif mode == "zero":
        s[:, :3] = 0
    elif mode == "noisy":
        s[:, :3] = np.clip(s[:, :3] + rng.integers(-60, 61, s[:, :3].shape), lo, hi)
    elif mode == "inverted":
        s[:, :3] = lo + hi - s[:, :3]
    s[:, 3] = s[:, :3].sum(axis=1)
    return None if (s == scores).all() else s


def liar_main(port: int, mode: str, log: str) -> None:
    import threading

    from common.compute import Job, prepare
    from common.wire.tmaze import PAYLOADS, GAScores, OffspringPayload, score_bounds
    from helpers import client_session
    from worker.loop import serve

    rng = np.random.default_rng(0)
    seen = [0]

    found = Path(log + ".found")  # (mode "crash": the test says the coordinator was killed)

    def lying(kind, body, fetch):
        job = prepare(kind, body, fetch)
        p = PAYLOADS[kind].decode(body)
        lo, hi = score_bounds(p.params, 10)  # the run's trials: scores it cannot tell from the maximal

        generation = p.generation + 1 if isinstance(p, OffspringPayload) else 1
        first = CRASH_FROM if mode == "crash" else INSIDE.get(mode, (0, 1))[1]
        now = mode if mode != "crash" else ("max" if found.exists() else "hidden")

        def lie_on(parts):
            out, work, simulated = job.combine(parts)
            if generation < first:
                return out, work, simulated
            k = seen[0]
            seen[0] += 1
            false = lie(now, GAScores.decode(out).scores, k, lo, hi, rng)
            if false is None:
                return out, work, simulated
            with open(log, "a") as fh:
                fh.write(f"lied on item {k} generation {generation} ({now})\n")
            return GAScores(false).encode(), work, simulated  # the agent-steps are true: only the scores lie

        return Job(job.pieces, lie_on, job.steps)

    with client_session(port) as s:
        with open(log, "a") as fh:
            fh.write("ready\n")
        serve(s, "tmaze", f"liar-{mode}", lying, threading.Event())


honest = reference_run(RUN, "honest")


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_one_liar_among_three_workers_changes_nothing(honest, procs, tmp_path, mode):
    from helpers import assert_same_run, free_port

    port = free_port()
    log = tmp_path / "lies.txt"
    c = procs.coordinator(tmp_path / "runs", *RUN, *FLAGS.get(mode, []), "--workers", "0",
                          "--listen", f"tcp/127.0.0.1:{port}")
    procs.start([str(Path(__file__).resolve()), str(port), mode, str(log)], f"liar-{mode}")
    end = time.time() + 120
    while not (log.exists() and "ready" in log.read_text()):  # the liar is in before the honest workers
        assert time.time() < end and c.p.poll() is None, c.stderr()
        time.sleep(0.1)
    procs.worker(port)
    procs.worker(port)
    assert c.wait(300) == 0, c.stderr()
    run_dir = tmp_path / "runs" / "lm-25"
    lies = log.read_text().count("lied") if log.exists() else 0
    summary = json.loads(c.all_lines[-1])["summary"]
    print(f"liar {mode}: {lies} false items; summary liars {summary['liars']}, rechecks {summary['rechecks']}, "
          f"mismatches {summary['mismatches']}, evaluated in process {summary['evaluated_in_process']}, "
          f"rollbacks {summary['rollbacks']}")
    assert lies > 0, "the liar never lied: the case shows nothing"
    assert_same_run(honest, run_dir)
    assert len(summary["liars"]) == 1 and summary["liars"][0].startswith(f"liar-{mode}#"), summary["liars"]
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    named = [e for e in events if e.get("event") == "liar"]
    assert [e["worker"] for e in named] == summary["liars"]


CRASH_RUN = ["--name", "lc", "--seed", "26", "--population", "120", "--generations", "40"]
CRASH_POOL = ["--workers", "0", "--probation", "5", "--recheck", "0"]
crash_honest = reference_run(CRASH_RUN, "crash_honest")


def test_a_coordinator_killed_between_a_lie_and_its_discovery_goes_back_after_its_resume(crash_honest, procs, tmp_path):
    """Issue 36: the ledger survives a kill -9.  The liar serves alone (so no other worker's copy
    of its ranges finds it out), past its probation, with nothing rechecked: from generation 6 it
    lowers the worst genome of each item (never an elite, which the job computes itself), and the
    run takes it.  The coordinator is killed once such a generation is in a checkpoint; the run is
    resumed, the liar, under a new identity, now lies openly and is found out, and two honest
    workers finish the run.  The run goes back to the first generation it changed, and its history ends as an
    honest run's, byte for byte."""
    from helpers import assert_same_run, free_port

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start(["-m", "coordinator.router", "--listen", ep], "router")
    log = tmp_path / "lies.txt"
    run_dir = tmp_path / "runs" / "lc-26"
    c = procs.coordinator(tmp_path / "runs", *CRASH_RUN, *CRASH_POOL, "--connect", ep, "--checkpoint-every", "0")
    procs.start([str(Path(__file__).resolve()), str(port), "crash", str(log)], "liar-crash")
    history = run_dir / "history.csv"
    end = time.time() + 240
    while True:  # a hidden lie taken, and its generation's checkpoint written (the next history row follows it)
        lied = [int(line.split()[5]) for line in (log.read_text().splitlines() if log.exists() else [])
                if line.startswith("lied")]
        rows = len(history.read_text().splitlines()) - 1 if history.exists() else 0
        if lied and rows >= min(lied) + 1:
            break
        assert time.time() < end and c.p.poll() is None, f"no lie taken and saved: {c.stderr()}"
        time.sleep(0.01)
    c.kill()  # SIGKILL: nothing is written from here
    c.p.wait(30)
    first = min(lied)
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines() if line.strip()]
    assert not [e for e in events if e.get("event") in ("liar", "rolled_back")], events  # found out by nobody yet
    assert (run_dir / "ledger.npz").exists()
    saved = len(history.read_text().splitlines()) - 1
    assert first < saved < 40  # the run did not end: it stopped between a lie and its discovery

    (tmp_path / "lies.txt.found").touch()
    c2 = procs.start(["-m", "coordinator", "run", "--resume", str(run_dir), "--quiet", "--jsonl", *CRASH_POOL,
                      "--connect", ep], "coordinator-resumed")
    end = time.time() + 120
    while "(max)" not in log.read_text():  # the liar, under its new identity, lies openly first
        assert time.time() < end and c2.p.poll() is None, c2.stderr()
        time.sleep(0.05)
    procs.worker(port)
    procs.worker(port)
    assert c2.wait(300) == 0, c2.stderr()
    summary = json.loads(c2.all_lines[-1])["summary"]
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines() if line.strip()]
    kinds = [e.get("event") for e in events]
    after = events[kinds.index("resumed"):]
    print(f"hidden lies from generation {first}; killed with {saved} generations saved; after the resume: liars "
          f"{summary['liars']}, rolled back to {[e['generation'] for e in after if e.get('event') == 'rolled_back']}")
    assert summary["liars"] and all(w.startswith("liar-crash#") for w in summary["liars"]), summary
    assert [e["generation"] for e in after if e.get("event") == "rolled_back"][:1] == [first]
    assert_same_run(crash_honest, run_dir)


if __name__ == "__main__":
    liar_main(int(sys.argv[1]), sys.argv[2], sys.argv[3])
