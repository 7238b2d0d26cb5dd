"""Bad input to every command: refused before anything is written, in argparse's way.

Every command and its options are read off the parsers themselves (`coordinator.cli.commands`,
`worker.cli.parser`), so that a new command, or a new numeric option, without a bad-input case
fails here.  Two layers:

- in process, for every option of every command that takes a value: not-a-number, infinite,
  huge and empty values each end in `SystemExit(2)` with the command's usage and one
  "error:" line, before the command runs, and nothing appears in the working directory;
- as a user runs them, each command's bad input of issue 20 (and more): exit 2, the usage line
  and one error line (a bad *file* in one line), no traceback, nothing written.

Then a run directory left by a coordinator stopped between making it and its first checkpoint:
it is resumed from generation 1, or taken over by a fresh start, and the run equals an
undisturbed one.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coordinator import cli
from worker import cli as worker_cli

ROOT = Path(__file__).resolve().parent.parent
BAD_VALUES = ("nan", "inf", "-inf", "1e400", "99999999999999999999", "-99999999999999999999", "", "x")
SMALL = ["--population", "20", "--generations", "3"]

# a valid command line of every command: each option's bad values are tried on it
BASE = {
    "run": ["run", "--workers", "0", "--out", "{d}/out"],
    "maze": ["maze"],
    "trace": ["trace", "--genome", "{g}"],
    "evaluate": ["evaluate", "--genome", "{g}", "--arrangements", "{a}"],
    "bench": ["bench"],
    "sweep": ["sweep", "basin", "--task", "3", "--genome", "{g}", "--out", "{d}/out"],
    "analyze": ["analyze", "{run}", "--out", "{d}/out"],
    "study": ["study", "{study}", "--out", "{d}/out"],
    "status": ["status"],
    "landscape": ["landscape", "--genomes", "10", "--in-process"],
}

# as a user runs them: (command line, text of the error line); one case at least per command
CASES = [
    (["run", "--trials", "0"], "--trials 0 is outside its range"),
    (["run", "--seed", "-1"], "--seed -1 is outside its range"),
    (["run", "--stop-after", "0"], "--stop-after 0 is outside"),
    (["run", "--workers", "-3"], "--workers -3 is outside its range -1.."),
    (["run", "--resume", "{run}", "--seed", "3"], "drop --seed"),
    (["maze", "--left", "31"], "--left 31 is outside the maze's Positions 1..30"),
    (["maze", "--right", "0"], "a Position must be at least 1"),
    (["trace", "--genome", "{g}", "--t-max", "0"], "--t-max 0 is outside"),
    (["trace", "--genome", "{g}", "--init", "nan"], "--init needs 12"),
    (["evaluate", "--genome", "{g}", "--arrangements", "{empty}"], "tasks 1 and 2 need at least one arrangement"),
    (["evaluate", "--genome", "{g}", "--arrangements", "{a}", "--beta", "nan"], "finite"),
    (["bench", "--seconds", "-1"], "--seconds -1.0 is outside"),
    (["bench", "--cores", "0"], "--cores 0 is outside"),
    (["sweep", "default", "--genome", "{g}", "--episodes", "-5"], "--episodes -5 is outside its range 1.."),
    (["sweep", "default", "--genome", "{g}", "--seed", "-1"], "--seed -1 is outside its range 0.."),
    (["sweep", "default", "--genome", "{g}", "--workers", "-3"], "--workers -3 is outside its range -1.."),
    (["sweep", "default", "--genome", "{g}", "--episodes", "2000000000"], "--episodes 2000000000 is outside"),
    (["sweep", "task3", "--genome", "{g}", "--episodes", "1000000"], "more than 10,000,000 at once"),
    (["sweep", "default", "--genome", "{g}", "--levels", "0.7"], "noise levels must lie in 0..0.5"),
    (["sweep", "basin", "--genome", "{g}"], "sweep basin needs --task"),
    (["sweep", "basin", "--genome", "{g}", "--task", "1", "--grid", "0"], "--grid 0 is outside"),
    (["sweep", "basin", "--genome", "{g}", "--task", "1", "--inputs", "0,0"], "two different input indices"),
    (["sweep", "basin", "--genome", "{g}", "--task", "1", "--inputs", "0,12"], "two different input indices"),
    (["sweep", "basin", "--genome", "{g}", "--task", "3", "--left", "31"], "--left 31 is outside"),
    (["sweep", "single", "--genome", "{g}", "--run", "{run}"], "drop --genome"),
    (["sweep", "nonsense", "--genome", "{g}"], "invalid choice"),
    (["analyze", "{run}", "--episodes", "-1"], "--episodes -1 is outside"),
    (["analyze", "{run}", "--agents", "0"], "generations lie in 1.."),
    (["analyze", "{run}", "--grid", "1"], "--grid 1 is outside"),
    (["study", "{badseed}"], "seed = 99999999999999999999 is outside"),
    (["study", "{study}", "--concurrency", "0"], "--concurrency 0 is outside"),
    (["study", "{study}", "--item-seconds", "0"], "--item-seconds 0.0 is outside"),
    (["landscape", "--genomes", "0"], "--genomes 0 is outside"),
    (["landscape", "--at", "x"], "--at needs comma-separated whole totals"),
    (["landscape", "--crashes", "often"], "--crashes must be one of per-step, per-contact"),
    (["status", "--timeout", "-1"], "--timeout -1.0 is outside"),
    (["status", "{d}"], "is not a run or study directory"),
    (["status", "--timeout", "nan"], "finite"),
    (["status", "--connect-timeout", "1e9"], "--connect-timeout 1000000000.0 is outside"),
    (["worker", "--warn-after", "nan"], "finite"),
    (["worker", "--warn-after", "-1"], "--warn-after -1.0 is outside"),
    (["worker", "--jobs", "0"], "--jobs 0 is outside"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Inputs of the cases: a genome, arrangements, study files and a run directory with two
    best genomes (made in process; nothing is evaluated)."""
    from common.model.genome import save_genome
    from coordinator.ga.rundir import RunDir
    from coordinator.spec import RunSpec

    d = tmp_path_factory.mktemp("inputs")
    save_genome(d / "g.npz", np.random.default_rng(5).uniform(-2, 2, 360))
    (d / "a.json").write_text(json.dumps({"task1": [3], "task2": [4], "task3": [[5, 6]]}))
    (d / "empty.json").write_text(json.dumps({"task1": [], "task2": [], "task3": []}))
    (d / "study.toml").write_text("name = 's'\nseeds = [1]\n[settings]\ngenerations = 2\npopulation = 10\n"
                                  "elites = 2\n[[cell]]\nname = 'a'\n")
    (d / "badseed.toml").write_text("name = 's'\nseeds = [99999999999999999999]\n[[cell]]\nname = 'a'\n")
    rd = RunDir.create(d / "runs", RunSpec().with_flat({"name": "r", "seed": 1, "generations": 2,
                                                        "population": 10, "elites": 2}))
    for g in (1, 2):
        rd.save_best(g, np.random.default_rng(g).uniform(-1, 1, 360), np.array([10, 10, 10, 30]))
    rd.unlock()
    return {"d": d, "g": d / "g.npz", "a": d / "a.json", "empty": d / "empty.json", "study": d / "study.toml",
            "badseed": d / "badseed.toml", "run": rd.path}


def _fill(args, files, d):
    return [a.format(**{**{k: str(v) for k, v in files.items()}, "d": str(d)}) for a in args]


def _tree(*roots) -> list[str]:
    return sorted(str(p) for r in roots for p in Path(r).rglob("*"))


def assert_refused(err: str, prog: str, message: str) -> None:
    """Exit-2 stderr: argparse's usage (its first line and indented continuation lines) and one
    error line; or, for a bad file, the error line alone.  No traceback."""
    lines = err.rstrip("\n").splitlines()
    assert lines and "Traceback" not in err, err
    last = lines[-1]
    assert message in last, err
    if len(lines) == 1:
        assert last.startswith(f"{prog}: ") and "error:" not in last, err  # a bad file: one line
        return
    assert lines[0].startswith(f"usage: {prog} ") and last.startswith(f"{prog}: error: "), err
    assert all(line.startswith(" ") for line in lines[1:-1]), err


def value_options(p) -> list[str]:
    """The options of parser `p` that take one value that is not free text: numbers, lists of
    numbers, Positions (names, paths and endpoints are text: "nan" is a valid file name)."""
    return [a.option_strings[0] for a in p._actions
            if a.option_strings and a.nargs is None and a.type not in (None, str)
            and getattr(a.type, "__name__", "") != "str"]


def test_every_command_has_cases():
    commands = set(cli.commands())
    assert commands == set(BASE), f"commands without a bad-input base line: {commands ^ set(BASE)}"
    assert commands | {"worker"} == {c[0][0] for c in CASES}, "every command needs its cases"
    assert {"run", "sweep", "analyze", "study", "status", "evaluate"} <= commands


@pytest.mark.parametrize("command", sorted(BASE))
def test_every_value_of_every_option_is_checked_before_the_command_runs(command, files, tmp_path, monkeypatch,
                                                                        capsys):
    monkeypatch.chdir(tmp_path)
    base = _fill(BASE[command], files, tmp_path)
    before = _tree(tmp_path, files["d"])
    args = cli.parse(base)  # the base line itself is good
    assert args.command == command
    value = args.value  # what the command runs on: one frozen value
    assert dataclasses.is_dataclass(value) and type(value).__dataclass_params__.frozen, type(value)
    options = value_options(cli.commands()[command])
    assert options, f"{command} has no value options?"
    tried = 0
    for opt in options:
        for bad in BAD_VALUES:
            capsys.readouterr()
            with pytest.raises(SystemExit) as e:
                cli.parse(base + [f"{opt}={bad}"])
            err = capsys.readouterr().err
            assert e.value.code == 2, (opt, bad, err)
            assert_refused(err, f"coordinator {command}", "")
            assert "error:" in err.splitlines()[-1], (opt, bad, err)  # an argument's error, the argparse way
            tried += 1
    assert tried == len(options) * len(BAD_VALUES)
    assert _tree(tmp_path, files["d"]) == before, "validation wrote something"


def test_every_value_of_every_worker_option_is_checked(capsys):
    worker_cli.parse([])
    options = value_options(worker_cli.parser())
    assert {"--jobs", "--warn-after", "--give-up-after", "--parent-pid", "--max-items"} <= set(options)
    for opt in options:
        for bad in BAD_VALUES + (("-1",) if opt in ("--warn-after", "--give-up-after") else ("-1", "0")):
            capsys.readouterr()
            with pytest.raises(SystemExit) as e:
                worker_cli.parse([f"{opt}={bad}"])
            err = capsys.readouterr().err
            assert e.value.code == 2, (opt, bad)
            lines = err.rstrip("\n").splitlines()
            assert lines[0].startswith("usage: worker ") and lines[-1].startswith("worker: error: "), err


@pytest.mark.parametrize("args, message", CASES, ids=[" ".join(c[0][:3]) for c in CASES])
def test_each_command_refuses_bad_input_and_writes_nothing(args, message, files, tmp_path):
    args = _fill(args, files, tmp_path)
    before = _tree(tmp_path, files["d"])
    prog = "worker" if args[0] == "worker" else "coordinator"
    argv = [sys.executable, "-m", "worker", *args[1:]] if prog == "worker" else \
        [sys.executable, "-m", "coordinator", *args]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert_refused(out.stderr, prog if prog == "worker" else f"coordinator {args[0]}", message)
    assert out.stdout == ""
    assert _tree(tmp_path, files["d"]) == before, "something was written"


# ---------------------------------------------------------------------- the unstarted run directory

def _unstarted(out: Path, run: list[str], without_history: bool = False) -> Path:
    """The run directory a coordinator leaves when it is killed after making it and before its
    first checkpoint (RunDir.create, then the process gone: its lock released)."""
    from coordinator.ga.rundir import RunDir

    spec = cli.parse(["run", "--out", str(out), *run]).value.spec
    rd = RunDir.create(out, spec)
    rd.event("started", spec=spec.flat())
    rd.unlock()
    if without_history:  # killed inside create, after settings.json
        (rd.path / "history.csv").unlink()
        (rd.path / "timing.csv").unlink()
    assert not (rd.path / "checkpoint.npz").exists()
    return rd.path


def test_a_run_directory_without_a_checkpoint_is_resumed_or_taken_over(procs, tmp_path):
    from helpers import assert_same_run, undisturbed_run

    run = ["--name", "u", "--seed", "4", *SMALL]
    (tmp_path / "ref").mkdir()
    ref, _ = undisturbed_run(tmp_path / "ref", run)

    # --resume: from generation 1 (history.csv gone too: killed inside RunDir.create)
    d = _unstarted(tmp_path / "a", run, without_history=True)
    c = procs.start(["-m", "coordinator", "run", "--resume", str(d), "--workers", "1", "--quiet"], "resume")
    assert c.wait() == 0, c.stderr()
    assert_same_run(ref, d)
    events = [json.loads(x) for x in (d / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events][:2] == ["started", "resumed"] and events[1]["generation"] == 1

    # a fresh start takes it over, with the same settings ...
    d = _unstarted(tmp_path / "b", run)
    c = procs.coordinator(tmp_path / "b", *run, "--workers", "1")
    assert c.wait() == 0, c.stderr()
    assert_same_run(ref, d)
    kinds = [json.loads(x)["event"] for x in (d / "events.jsonl").read_text().splitlines()]
    assert kinds[:3] == ["started", "taken_over", "started"]  # the first attempt's record kept

    # ... or with other settings: the first settings are kept beside, nothing lost
    d = _unstarted(tmp_path / "c", ["--name", "u", "--seed", "4", "--population", "30", "--generations", "2"])
    first = (d / "settings.json").read_text()
    c = procs.coordinator(tmp_path / "c", *run, "--workers", "1")
    assert c.wait() == 0, c.stderr()
    assert_same_run(ref, d)
    kept = list(d.glob("settings.unstarted-*.json"))
    assert len(kept) == 1 and kept[0].read_text() == first


def test_a_run_directory_with_generations_is_still_protected(tmp_path):
    """A directory whose checkpoint is gone but which holds generations is no 'unstarted' one:
    a fresh start still refuses it, and so does --resume, and nothing is changed."""
    from coordinator.ga.rundir import RunDir

    d = _unstarted(tmp_path, ["--name", "p", "--seed", "1", *SMALL])
    rd = RunDir.open(d)
    rd.append("history.csv", [1, 10, 10, 10, 30, "1.0", "1.0", 100])
    assert not RunDir.unstarted(d)
    before = _tree(d), (d / "history.csv").read_text()
    for args in (["run", "--out", str(tmp_path), "--name", "p", "--seed", "1", *SMALL, "--workers", "0"],
                 ["run", "--resume", str(d), "--workers", "0"]):
        out = subprocess.run([sys.executable, "-m", "coordinator", *args], capture_output=True, text=True,
                             timeout=60, cwd=ROOT)
        assert out.returncode == 2 and ("already holds a run" in out.stderr or "nothing to resume" in out.stderr)
        assert "Traceback" not in out.stderr
    assert (_tree(d), (d / "history.csv").read_text()) == before


def test_a_worker_given_malformed_identities_says_so_and_serves_without_them(tmp_path):
    """TMAZE_LOCAL_IDENTITIES (set by a coordinator for the workers it starts) that does not
    decode is reported in one line and ignored: the worker goes on as any other would."""
    from helpers import free_port

    env = {**os.environ, "TMAZE_LOCAL_IDENTITIES": "not json"}
    p = subprocess.Popen([sys.executable, "-m", "worker", "--jobs", "1", "--connect", f"tcp/127.0.0.1:{free_port()}",
                          "--warn-after", "1"], stderr=subprocess.PIPE, text=True, env=env,
                         cwd=Path(__file__).resolve().parent.parent)
    try:
        first = p.stderr.readline()
        assert "ignoring the identities given at start" in first and "TMAZE_LOCAL_IDENTITIES" in first
        assert p.poll() is None  # still running: waiting for its router
    finally:
        p.kill()
        p.wait()


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_worker_that_reaches_no_router_gives_up_with_one_line_per_process(jobs):
    """A mistyped endpoint ends: after --give-up-after seconds without a router each process says
    where it looked and the worker exits 1 (its processes are not restarted)."""
    from helpers import free_port

    port = free_port()
    out = subprocess.run([sys.executable, "-m", "worker", "--jobs", str(jobs), "--connect", f"tcp/127.0.0.1:{port}",
                          "--give-up-after", "1", "--warn-after", "0"], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert out.returncode == 1, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == jobs, out.stderr
    assert all(f"no router reached at tcp/127.0.0.1:{port} in 1 s; stopping" in ln for ln in lines), out.stderr
    assert "Traceback" not in out.stderr and ".rs:" not in out.stderr


def test_ctrl_c_stops_a_one_process_worker_still_waiting_for_its_router():
    """`worker --jobs 1` blocked in zenoh's open (no router yet) ends at Ctrl-C, not when it connects."""
    import signal as sig

    from helpers import free_port

    p = subprocess.Popen([sys.executable, "-m", "worker", "--jobs", "1", "--connect", f"tcp/127.0.0.1:{free_port()}",
                          "--give-up-after", "0", "--warn-after", "1"], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert "not connected to a router" in p.stderr.readline()  # it is inside zenoh.open, waiting
        p.send_signal(sig.SIGINT)
        assert p.wait(20) != 0
    finally:
        p.kill()
        p.wait()
