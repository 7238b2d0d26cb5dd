"""The settings of `worker`, `coordinator status` and the study file, walked field by field: every
one has its help and a default within its bounds, a value past a bound is refused (as a flag:
argparse's usage line and one error line naming the flag, exit 2), and each command's flags are
its settings' fields and the shared Zenoh connection flags, nothing written by hand.  Then the
chunk policy, built from the pool settings only."""
from __future__ import annotations

import os

import pytest

from common.settings import SettingsError, check_value, fields, from_mapping
from coordinator import cli
from coordinator.pool.policy import ItemPolicy
from coordinator.pool.settings import PoolSettings
from coordinator.status import StatusSettings
from coordinator.study.spec import AgentSettings, StudyOptions, parse_study
from worker import cli as worker_cli

ZENOH_FLAGS = {"--connect", "--listen", "--mode", "--zenoh-config", "--namespace"}
FLAGGED = {"worker": worker_cli.WorkerSettings, "status": StatusSettings}
FILED = (StudyOptions, AgentSettings)


def _past(f) -> list:
    """Values just past the bounds of field `f` (and one outside its choices)."""
    m, out = f.metadata, []
    step = 0.5 if isinstance(m["hi"] if m["lo"] is None else m["lo"], float) else 1
    if m["lo"] is not None:
        out.append(m["lo"] - step)
    if m["hi"] is not None:
        out.append(m["hi"] + step)
    if m["choices"] is not None:
        out.append("nonsense")
    return out


@pytest.mark.parametrize("cls", [*FLAGGED.values(), *FILED], ids=lambda c: c.__name__)
def test_every_field_has_help_and_a_default_within_its_bounds(cls):
    assert fields(cls), cls
    for f in fields(cls):
        assert len(f.metadata["help"]) > 10, f.name
        check_value(cls, f.name, f.default)  # raises past a bound
        numeric = isinstance(f.default, (int, float)) and not isinstance(f.default, bool) or f.default is None
        if numeric and f.metadata["choices"] is None and f.metadata["check"] is None:
            assert f.metadata["lo"] is not None and f.metadata["hi"] is not None, f"{cls.__name__}.{f.name} unbounded"
    cls()  # the defaults make a valid instance


def _parse(command: str, argv: list[str]):
    return (worker_cli.parse(argv) if command == "worker" else cli.parse([command, *argv]).value).settings


def _read(command: str, argv: list[str]):
    """argparse alone: the settings mechanism checks each value as the parser reads it."""
    return worker_cli.parser().parse_args(argv) if command == "worker" else cli.parser().parse_args([command, *argv])


def _options(command: str) -> set[str]:
    p = worker_cli.parser() if command == "worker" else cli.commands()["status"]
    return {s for a in p._actions for s in a.option_strings if s not in ("-h", "--help")}


@pytest.mark.parametrize("command", sorted(FLAGGED))
def test_each_flag_is_a_settings_field_and_checked_as_it_is_read(command, capsys):
    cls = FLAGGED[command]
    flags = {"--" + f.name.replace("_", "-") for f in fields(cls)}
    shorts = {f.metadata["short"] for f in fields(cls) if f.metadata["short"]}
    assert _options(command) == flags | shorts | ZENOH_FLAGS, "a flag written by hand"
    tried = 0
    for f in fields(cls):
        flag = "--" + f.name.replace("_", "-")
        for bad in _past(f):
            capsys.readouterr()
            with pytest.raises(SystemExit) as e:
                _read(command, [f"{flag}={bad}"])
            lines = capsys.readouterr().err.rstrip("\n").splitlines()
            prog = "worker" if command == "worker" else "coordinator status"
            assert e.value.code == 2 and lines[0].startswith(f"usage: {prog} "), lines
            assert lines[-1].startswith(f"{prog}: error: {flag} "), lines
            assert "outside its range" in lines[-1] or "must be one of" in lines[-1], lines
            tried += 1
    assert tried >= len([f for f in fields(cls) if f.metadata["lo"] is not None])


@pytest.mark.parametrize("command", sorted(FLAGGED))
def test_the_defaults_are_the_fields_and_a_flag_given_wins(command):
    cls = FLAGGED[command]
    args = _parse(command, [])
    for f in fields(cls):
        assert getattr(args, f.name) == f.default, f.name
    switches = [f for f in fields(cls) if isinstance(f.default, bool)]
    if switches:
        args = _parse(command, ["--" + f.name.replace("_", "-") for f in switches])
        assert all(getattr(args, f.name) is True for f in switches)


def test_worker_flags_keep_their_spellings():
    args = worker_cli.parse(["-j", "3", "--max-items", "5", "--warn-after", "0", "--log-level", "DEBUG"]).settings
    assert (args.jobs, args.max_items, args.warn_after, args.log_level) == (3, 5, 0.0, "DEBUG")
    text = worker_cli.parser().format_help()
    assert "--jobs JOBS, -j JOBS" in text and "(default: the cores over the processes)" in text
    assert "--max-items" not in text
    assert worker_cli.compute_threads(worker_cli.WorkerSettings(jobs=1)) == (os.cpu_count() or 1)
    assert worker_cli.compute_threads(worker_cli.WorkerSettings(jobs=64, threads=3)) == 3
    from worker.loop import NO_JOB_WARN_S

    assert worker_cli.WorkerSettings().warn_after == NO_JOB_WARN_S


@pytest.mark.parametrize("cls", FILED, ids=lambda c: c.__name__)
def test_study_file_settings_past_a_bound_are_refused(cls):
    for f in fields(cls):
        assert not f.metadata["flag"]  # a key of the file, not a flag
        for bad in _past(f) + ([] if f.metadata["check"] is None else ["generation:0"]):
            with pytest.raises(SettingsError, match=f.name):
                from_mapping(cls, {f.name: bad})
            data = {"name": "s", "seeds": [1]}
            data.update({"agents": {f.name: bad}} if cls is AgentSettings else {f.name: bad})
            with pytest.raises(SettingsError, match=f"^study: .*{f.name}"):
                parse_study(data)


def test_a_study_file_without_its_settings_takes_the_fields_defaults():
    study = parse_study({"name": "s", "seeds": [1]})
    assert study.fingerprint_every == StudyOptions().fingerprint_every
    assert (str(study.agent1), str(study.agent2)) == (AgentSettings().agent1, AgentSettings().agent2)
    study = parse_study({"name": "s", "seeds": [1], "fingerprint_every": 3, "agents": {"agent2": "generation:7"}})
    assert study.fingerprint_every == 3 and str(study.agent2) == "generation:7"


def test_the_chunk_policy_is_built_from_the_pool_settings():
    default, pool = ItemPolicy(), PoolSettings()
    assert (default.target_s, default.recheck) == (pool.item_seconds, pool.recheck)
    given = ItemPolicy.of(PoolSettings(item_seconds=0.7, recheck=0.2))
    assert (given.target_s, given.recheck) == (0.7, 0.2)
    assert {k: v for k, v in vars(given).items() if k not in ("target_s", "recheck")} == \
           {k: v for k, v in vars(default).items() if k not in ("target_s", "recheck")}
    assert f"x {default.items_per_s:.0f} workers" in {f.name: f for f in fields(PoolSettings)}["item_seconds"].metadata["help"]
