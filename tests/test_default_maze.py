"""The default maze changed (issue 17's verdict) without changing any run that already exists.

A new run's maze is DEFAULT_MAZE, recorded with its text.  The maze built in code (BUILTIN_MAZE),
which every run before the change recorded as `{"file": null, "text": null}`, is named by its
shipped name and still records as nulls: the kept runs' spec hashes and mazes hold.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from common.model.maze import (BUILTIN_MAZE, DEFAULT_MAZE, MAZE_DIR, MazeError, builtin_maze, format_maze,
                               load_maze, shipped_maze, shipped_names)
from common.settings import SettingsError
from coordinator.ga.rundir import RunDir
from coordinator.spec import MazeSource, RunSpec
from coordinator.study.spec import load_study

ROOT = Path(__file__).resolve().parent.parent
KEPT = ROOT / "docs" / "study"


def same_maze(a, b) -> bool:
    return (np.array_equal(a.grid, b.grid) and a.start == b.start and a.left_end == b.left_end
            and a.right_end == b.right_end and a.token_offsets == b.token_offsets
            and a.anchor == b.anchor and a.positions == b.positions)


def test_a_new_run_gets_the_default_maze_recorded_with_its_text():
    spec = RunSpec()
    assert spec.maze.file == DEFAULT_MAZE and spec.maze.name == DEFAULT_MAZE
    assert spec.maze.text == format_maze(load_maze(MAZE_DIR / f"{DEFAULT_MAZE}.maze"))
    assert same_maze(spec.maze.load(), shipped_maze(DEFAULT_MAZE))
    assert not same_maze(spec.maze.load(), builtin_maze())
    assert RunSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec


def test_the_built_in_maze_is_its_shipped_file_and_records_as_nulls():
    assert BUILTIN_MAZE in shipped_names() and DEFAULT_MAZE in shipped_names()
    assert same_maze(load_maze(MAZE_DIR / f"{BUILTIN_MAZE}.maze"), builtin_maze())
    spec = RunSpec().with_flat({"maze": BUILTIN_MAZE})
    assert spec.maze == MazeSource(None, None) and spec.maze.name == BUILTIN_MAZE
    assert spec.to_json()["maze"] == {"file": None, "text": None}
    assert same_maze(spec.maze.load(), builtin_maze())


@pytest.mark.parametrize("maze", [DEFAULT_MAZE, BUILTIN_MAZE, "common/model/mazes/stem3-climb53-side.maze"])
def test_flat_settings_read_back_to_the_same_spec(maze):
    spec = RunSpec().with_flat({"maze": maze, "seed": 4})
    assert RunSpec().with_flat(spec.flat()) == spec


def test_an_unknown_name_is_refused_naming_the_shipped_mazes():
    with pytest.raises(SettingsError, match=f"no shipped maze or file called 'stem9-climb99'.*{DEFAULT_MAZE}"):
        RunSpec().with_flat({"maze": "stem9-climb99"})
    with pytest.raises(SettingsError, match="cannot read maze file"):
        RunSpec().with_flat({"maze": "no/such.maze"})
    with pytest.raises(MazeError, match=DEFAULT_MAZE):
        shipped_maze("stem9-climb99")
    with pytest.raises(SettingsError, match="shipped maze's name or a file name"):
        MazeSource.read("")


def test_a_path_still_names_a_file_and_records_it():
    path = f"common/model/mazes/{DEFAULT_MAZE}.maze"
    by_path = RunSpec().with_flat({"maze": str(ROOT / path)}).maze
    assert by_path.file == str(ROOT / path) and by_path.text == RunSpec().maze.text


@pytest.mark.parametrize("study, cell, kept", [
    ("paper.toml", "default", "paper/runs"),
    ("reconstruction-full.toml", "s3c60-bar", "reconstruction-full/runs"),
])
def test_the_kept_studies_keep_their_spec_hashes(study, cell, kept):
    """The study files name their maze, so the change of default does not rerun them."""
    s = load_study(ROOT / "studies" / study)
    (c,) = [c for c in s.cells if c.name == cell]
    dirs = sorted((KEPT / kept).glob(f"{cell}-*"))
    assert len(dirs) >= 10
    for d in dirs:
        seed = int(d.name.rsplit("-", 1)[1])
        recorded = json.loads((d / "settings.json").read_text())
        assert c.run_spec(seed).hash() == recorded["spec_hash"], d


def test_a_run_recorded_before_the_change_keeps_the_built_in_maze():
    rd = RunDir.open(KEPT / "paper" / "runs" / "default-1")
    assert rd.spec.maze == MazeSource(None, None) and rd.spec.maze.name == BUILTIN_MAZE
    assert same_maze(rd.spec.maze.load(), builtin_maze())
