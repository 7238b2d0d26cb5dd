"""The model commands (maze, trace, evaluate, bench) and their errors, as a user runs them."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from common.model.genome import GenomeError, load_genome, save_genome, split
from common.model.maze import BUILTIN_MAZE, MazeError, builtin_maze, format_maze, parse_maze

ROOT = Path(__file__).resolve().parent.parent


def cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "coordinator", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def genome_file(tmp_path_factory):
    g = np.random.default_rng(11).uniform(-2, 2, 360)
    p = tmp_path_factory.mktemp("g") / "g.npz"
    save_genome(p, g)
    return p, g


def test_maze_json_matches_the_spec_and_the_reference():
    out = cli("maze", BUILTIN_MAZE, "--left", "3", "--right", "7", "--json")  # the reference's maze
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert m["grid"] == ref.default_grid()
    assert m["start"] == [54, 13] and m["left_end"] == [[1, 1], [2, 1], [3, 1]]
    cells = ref.token_cells_by_name(3, 7)
    assert sorted(map(tuple, m["token_cells"]["L"])) == sorted(cells["L"])
    assert sorted(map(tuple, m["token_cells"]["R"])) == sorted(cells["R"])


def test_trace_json_is_the_reference_episode(genome_file):
    path, g = genome_file
    out = cli("trace", "--genome", str(path), "--left", "12", "--json", "--maze", BUILTIN_MAZE)
    assert out.returncode == 0, out.stderr
    t = json.loads(out.stdout)
    r = ref.run_episode(g, 12, None)
    assert t["judgment"] == r["judgment"] and t["steps"] == r["steps"] and t["crashes"] == r["crashes"]
    assert [tuple(p) for p in t["positions"]] == [tuple(p) for p in r["positions"]]
    assert np.allclose(t["motor"], r["motor"], atol=1e-12)
    assert t["perceived"] == r["perceived"] and len(t["motor"]) == t["steps"]
    drawn = cli("trace", "--genome", str(path), "--left", "12")
    assert drawn.returncode == 0 and "judgment" in drawn.stdout and "*" in drawn.stdout


def test_evaluate_equals_the_reference_scores(genome_file, tmp_path):
    path, g = genome_file
    arr = {"task1": [1, 5, 9, 13, 17, 21, 25, 29, 30, 2], "task2": [3, 6, 9, 12, 15, 18, 21, 24, 27, 30],
           "task3": [[1, 30], [30, 1], [5, 5], [10, 20], [20, 10], [2, 3], [3, 2], [15, 16], [16, 15], [29, 28]]}
    a = tmp_path / "a.json"
    a.write_text(json.dumps(arr))
    out = cli("evaluate", "--genome", str(path), "--arrangements", str(a), "--json", "--maze", BUILTIN_MAZE)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == ref.evaluate_genome(g, arr["task1"], arr["task2"], arr["task3"])


def test_bad_genome_files_are_refused_naming_the_array(tmp_path):
    good = np.zeros(360)
    parts = {k: v.copy() for k, v in split(good).items()}
    parts["W2"] = np.zeros((15, 11))
    bad = tmp_path / "shape.npz"
    np.savez(bad, **parts)
    out = cli("trace", "--genome", str(bad))
    assert out.returncode == 2 and "W2" in out.stderr and "Traceback" not in out.stderr
    parts = {k: v.copy() for k, v in split(good).items()}
    parts["eta"][3] = np.nan
    nan = tmp_path / "nan.npz"
    np.savez(nan, **parts)
    with pytest.raises(GenomeError, match="eta"):
        load_genome(nan)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"definitely not a zip")
    out = cli("trace", "--genome", str(junk))
    assert out.returncode == 2 and "not a readable" in out.stderr
    assert cli("trace", "--genome", str(tmp_path / "missing.npz")).returncode == 2


def test_bad_arguments_and_files_get_clear_errors(tmp_path, genome_file):
    assert cli("maze", "--left", "31").returncode == 2
    out = cli("maze", "--bogus")
    assert out.returncode == 2 and "unrecognized" in out.stderr
    out = cli("trace", "--genome", str(genome_file[0]), "--init", "1,2,3")
    assert out.returncode == 2 and "12" in out.stderr
    bad = tmp_path / "a.json"
    bad.write_text('{"task1": [0], "task2": [1], "task3": [[1, 2]]}')
    out = cli("evaluate", "--genome", str(genome_file[0]), "--arrangements", str(bad))
    assert out.returncode == 2 and "1..30" in out.stderr
    bad.write_text("{not json")
    assert cli("evaluate", "--genome", str(genome_file[0]), "--arrangements", str(bad)).returncode == 2
    out = cli("run", "--resume", str(tmp_path), "--seed", "3")
    assert out.returncode == 2 and "drop --seed" in out.stderr
    out = cli("run", "--resume", str(tmp_path), "--workers", "0")
    assert out.returncode == 2 and "not a run directory" in out.stderr
    toml = tmp_path / "run.toml"
    toml.write_text("seed = 3\ncolour = 'blue'\n")
    out = cli("run", "--config", str(toml), "--workers", "0", "--out", str(tmp_path / "r"))
    assert out.returncode == 2 and "colour" in out.stderr


def test_bench_json_reports_rates():
    out = cli("bench", "--json", "--seconds", "0.2", timeout=300)
    assert out.returncode == 0, out.stderr
    b = json.loads(out.stdout)
    assert set(b) == {"agent_steps_per_s_1core", "agent_steps_per_s_all", "cores", "simulated_steps_per_s_1core",
                      "simulated_fraction"}
    assert 0 < b["simulated_fraction"] < 1 and b["simulated_steps_per_s_1core"] < b["agent_steps_per_s_1core"]
    assert b["agent_steps_per_s_1core"] > 0 and b["agent_steps_per_s_all"] > 0 and b["cores"] >= 1


def test_maze_file_round_trips():
    m = builtin_maze()
    assert np.array_equal(parse_maze(format_maze(m)).grid, m.grid)


@pytest.mark.parametrize("mutate, message", [
    (lambda t: t.replace("###########################\n#<", "##########.################\n#<", 1), "not closed"),
    (lambda t: t.replace("S", "."), "exactly one start"),
    (lambda t: t.replace("#<.", "###", 1).replace("#<.", "###", 1).replace("#<.", "###", 1), "left end"),
    (lambda t: t.replace("anchor: 5 13", "anchor: 5 1"), "token"),
    (lambda t: t.replace("positions: 30", "positions: 60"), "token"),
    (lambda t: t + "colour: blue\n", "unknown setting"),
    (lambda t: t.replace("token L: 0,-1 0,0", "token L: a,b"), "dr,dc"),
])
def test_bad_maze_files_are_refused_with_a_reason(tmp_path, mutate, message):
    text = mutate(format_maze(builtin_maze()))
    with pytest.raises(MazeError, match=message):
        parse_maze(text)
    f = tmp_path / "bad.maze"
    f.write_text(text)
    out = cli("maze", "--maze", str(f))
    assert out.returncode == 2 and "Traceback" not in out.stderr


def test_unreachable_end_is_refused():
    m = builtin_maze()
    g = m.grid.copy()
    g[1:4, 10] = 1  # wall off the left arm
    with pytest.raises(MazeError, match="left end"):
        type(m)(grid=g, start=m.start, left_end=m.left_end, right_end=m.right_end,
                token_offsets=m.token_offsets, anchor=m.anchor, positions=m.positions)


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory, genome_file):
    d = tmp_path_factory.mktemp("bad")
    good = Path(genome_file[0]).read_bytes()
    (d / "trunc.npz").write_bytes(good[:500])
    flipped = bytearray(good)
    flipped[len(flipped) // 2] ^= 0xFF
    (d / "flip.npz").write_bytes(bytes(flipped))
    np.save(d / "plain.npy", np.zeros(360))
    (d / "bin.bin").write_bytes(b"\x00\xff\xfe binary")
    for name, arr in (("a17", {"task1": [1.7], "task2": [1], "task3": [[1, 2]]}),
                      ("a12", {"task1": [[]] * 12, "task2": [1], "task3": [[1, 2]]}),
                      ("ahuge", {"task1": [1] * 1_000_000, "task2": [1], "task3": [[1, 2]]})):
        (d / f"{name}.json").write_text(json.dumps(arr))
    for name, text in (("seed", "seed = 99999999999999999999\n"), ("workers", 'workers = "x"\n'),
                       ("pop", "population = true\n")):
        (d / f"{name}.toml").write_text(text)
    return d


@pytest.mark.parametrize("args, message", [
    (["trace", "--genome", "{d}/trunc.npz"], "not a readable .npz"),
    (["trace", "--genome", "{d}/flip.npz"], "genome file"),
    (["trace", "--genome", "{d}/plain.npy"], "not a readable .npz"),
    (["sweep", "single", "--genome", "{d}/trunc.npz", "--in-process", "--out", "{d}/out"], "not a readable .npz"),
    (["evaluate", "--genome", "{g}", "--arrangements", "{d}/a17.json"], "whole-number Positions"),
    (["evaluate", "--genome", "{g}", "--arrangements", "{d}/a12.json"], "whole-number Positions"),
    (["evaluate", "--genome", "{g}", "--arrangements", "{d}/ahuge.json"], "more than 1000"),
    (["run", "--name", "a/b", "--out", "{d}/out"], "run name"),
    (["run", "--name", "", "--out", "{d}/out"], "run name"),
    (["run", "--config", "{d}/seed.toml", "--out", "{d}/out"], "seed"),
    (["run", "--config", "{d}/workers.toml", "--workers", "0", "--out", "{d}/out"], "workers must be an integer"),
    (["run", "--config", "{d}/pop.toml", "--out", "{d}/out"], "population must be an integer"),
    (["run", "--config", "{d}/bin.bin", "--out", "{d}/out"], "not a text file"),
    (["run", "--maze", "{d}/bin.bin", "--out", "{d}/out"], "not a text file"),
    (["run", "--trials", "20000", "--out", "{d}/out"], "--trials 20000 is outside"),
    (["run", "--t-max", "1000000000", "--out", "{d}/out"], "--t-max 1000000000 is outside"),
    (["run", "--resume", "{d}/flip.npz"], "not a run directory"),
])
def test_every_bad_input_is_one_line_exit_2_and_nothing_written(bad_inputs, genome_file, args, message):
    args = [a.format(d=bad_inputs, g=genome_file[0]) for a in args]
    out = cli(*args)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert message in lines[-1] and "Traceback" not in out.stderr, out.stderr
    # one line (a bad file), or a bad argument the argparse way: usage, then one error line
    assert len(lines) == 1 or lines[0].startswith("usage: coordinator ") and \
        all(x.startswith(" ") for x in lines[1:-1]) and ": error: " in lines[-1], out.stderr
    assert not (bad_inputs / "out").exists()
