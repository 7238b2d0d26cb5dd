"""`common/model/mazecheck.py` and `coordinator maze FILE --check`: the paper's statements about the maze."""
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from common.model.maze import BUILTIN_MAZE, DEFAULT_MAZE, Maze, builtin_maze, load_maze
from common.model.mazecheck import check_maze

ROOT = Path(__file__).resolve().parent.parent
IDS = ("token-rows", "tokens-centred", "climb-59", "left-49", "pairs-passable", "tokens-distinct")
ALL = dict.fromkeys(IDS, True)

# The expected result of every check on every maze file of the project.
EXPECTED = {
    "built-in": {**ALL, "climb-59": False, "left-49": False},
    "common/model/mazes/stem5-climb53-pair.maze": {**ALL, "climb-59": False, "left-49": False},
    "common/model/mazes/stem3-climb60-side.maze": ALL,
    "common/model/mazes/stem3-climb60-bar.maze": ALL,
    "common/model/mazes/stem3-climb53-side.maze": {**ALL, "climb-59": False},
    "common/model/mazes/stem5-climb60-pair.maze": {**ALL, "left-49": False},
    # the built-in maze with L at columns 11-12 and R at 14-15: off centre, so tokens-centred fails too
    "benchmarks/mazes/tokens-apart.maze": {**ALL, "tokens-centred": False, "climb-59": False, "left-49": False},
}


def cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "coordinator", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def results(maze) -> dict:
    checks = check_maze(maze)
    assert [c.id for c in checks] == list(IDS)
    return {c.id: c.holds for c in checks}


def test_every_maze_file_is_listed():
    files = {str(p.relative_to(ROOT)) for p in ROOT.glob("common/model/mazes/*.maze")}
    files |= {str(p.relative_to(ROOT)) for p in ROOT.glob("benchmarks/mazes/*.maze")}
    assert files == set(EXPECTED) - {"built-in"}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_maze_file_meets_the_expected_statements(name):
    maze = builtin_maze() if name == "built-in" else load_maze(ROOT / name)
    assert results(maze) == EXPECTED[name]


def test_details_carry_the_numbers():
    d = {c.id: c for c in check_maze(builtin_maze())}
    assert "crotch row 4" in d["token-rows"].detail and "row 34" in d["token-rows"].detail
    assert "F = 53" in d["climb-59"].detail
    assert "(5, 13)" in d["left-49"].detail and "2 free left moves" in d["left-49"].detail
    assert "900 of 900 pairs" in d["pairs-passable"].detail and "60 of 60" in d["pairs-passable"].detail
    side = {c.id: c for c in check_maze(load_maze(ROOT / "common/model/mazes/stem3-climb60-side.maze"))}
    assert "F = 60" in side["climb-59"].detail and "after 12 right moves" in side["climb-59"].detail
    assert "1 free left move," in side["left-49"].detail
    bar = {c.id: c for c in check_maze(load_maze(ROOT / "common/model/mazes/stem3-climb60-bar.maze"))}
    assert "31 rows" in bar["token-rows"].detail and bar["token-rows"].holds  # the 2-row bar spills one row
    assert "(the same)" in bar["tokens-distinct"].detail  # same code at first contact, sets still differ
    assert all(isinstance(c.detail, str) and "\n" not in c.detail for c in d.values())


def stem3(**changes) -> Maze:
    return replace(load_maze(ROOT / "common/model/mazes/stem3-climb60-side.maze"), **changes)


def test_the_pair_tokens_close_a_3_wide_stem():
    maze = stem3(token_offsets={"L": ((0, -1), (0, 0)), "R": ((0, 0), (0, 1))}, name="stem3-pair")
    r = results(maze)
    assert r == {**ALL, "pairs-passable": False}
    c = check_maze(maze)[4]
    # blocked at p == q (the union fills the row) and at |p - q| == 1 (the gaps alternate sides)
    assert "812 of 900 pairs" in c.detail and "L at 1, R at 1" in c.detail and "60 of 60" in c.detail


def test_a_single_token_closing_the_stem_is_reported():
    maze = stem3(token_offsets={"L": ((0, -1), (0, 0), (0, 1)), "R": ((0, 0),)}, name="wall")
    c = check_maze(maze)[4]
    assert not c.holds and "30 of 60 single tokens" in c.detail and "L at 1" in c.detail


def test_identical_tokens_are_not_two_types():
    maze = stem3(token_offsets={"L": ((0, 0),), "R": ((0, 0),)}, name="same")
    assert results(maze) == {**ALL, "tokens-distinct": False}
    assert "sets equal" in check_maze(maze)[5].detail


def test_a_crotch_in_the_wrong_place_fails_token_rows():
    assert not results(stem3(anchor=(6, 13)))["token-rows"]
    assert not results(stem3(positions=20))["token-rows"]


def test_a_right_arm_out_of_reach_fails_climb_59():
    base = stem3()
    grid = base.grid.copy()
    grid[2, 20] = 1  # a wall across row 2 of the crossbar, on the way from (2, 13) to (2, 25)
    maze = replace(base, grid=grid)
    c = check_maze(maze)[2]
    assert not c.holds and "crashes before the right end" in c.detail


def test_cli_check_on_the_side_maze_holds():
    out = cli("maze", "common/model/mazes/stem3-climb60-side.maze", "--check")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines[:6]] == [f"[ok]   {i}" for i in IDS]
    assert sum(ln.startswith("[ok]") for ln in lines) == 6 and lines[-1] == "6 of 6 statements hold"


def test_cli_check_on_the_built_in_maze_fails_naming_climb_59():
    out = cli("maze", BUILTIN_MAZE, "--check")
    assert out.returncode == 1, out.stderr
    assert any(ln.startswith("[FAIL] climb-59:") for ln in out.stdout.splitlines())
    assert out.stdout.splitlines()[-1] == "4 of 6 statements hold"
    j = cli("maze", "--check", "--json", "--maze", BUILTIN_MAZE)
    assert j.returncode == 1
    checks = json.loads(j.stdout)
    assert [c["id"] for c in checks] == list(IDS)
    assert {c["id"]: c["holds"] for c in checks} == EXPECTED["built-in"]
    assert set(checks[0]) == {"id", "statement", "holds", "detail"}


def test_cli_maze_file_errors_and_the_old_interface(tmp_path):
    bad = tmp_path / "bad.maze"
    bad.write_text("###\n#S#\n###\n")
    for args in (("maze", str(bad), "--check"), ("maze", str(tmp_path / "missing.maze"), "--check"),
                 ("maze", "--check", "--left", "3"),
                 ("maze", str(bad), "--maze", str(bad))):
        out = cli(*args)
        assert out.returncode == 2, (args, out.stdout)
        assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    old = cli("maze", "--maze", "common/model/mazes/stem3-climb60-side.maze", "--left", "2")
    new = cli("maze", "common/model/mazes/stem3-climb60-side.maze", "--left", "2")
    assert old.returncode == new.returncode == 0 and old.stdout == new.stdout and "L" in new.stdout
    # no maze given: a new run's maze, the same by its name and by its file
    assert cli("maze").stdout == cli("maze", DEFAULT_MAZE).stdout == \
        cli("maze", f"common/model/mazes/{DEFAULT_MAZE}.maze").stdout
    assert cli("maze", "--check").returncode == 0  # the default maze meets all six statements
