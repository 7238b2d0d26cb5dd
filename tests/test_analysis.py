"""Analysis sweeps: the pool computes exactly the episodes computed in-process; noise is a
function of (seed, genome, condition); interrupted sweeps reuse their cache; the report loads."""
import json
import re

import numpy as np
import pytest

from common.model.evaluate import evaluate_episodes
from common.model.genome import genome_key, random_genomes
from coordinator.analysis.sweeps import (Condition, Sweeper, initial_inputs, probabilities, sweep_basin,
                                         sweep_default, sweep_single, sweep_task3)
from helpers import Procs, images_loaded_in_chromium


@pytest.fixture(scope="module")
def genomes():
    g = random_genomes(np.random.default_rng(3), 2)
    g[1] = np.random.default_rng(4).uniform(-3, 3, 360)  # more varied behaviour
    return g


def test_noise_depends_only_on_seed_genome_and_condition(genomes):
    k = genome_key(genomes[0])
    c = Condition(0, 5, 0, 0.3, 50)
    a, b = initial_inputs(7, k, c), initial_inputs(7, k, c)
    assert np.array_equal(a, b) and a.shape == (50, 12)
    assert np.abs(a - 0.5).max() <= 0.3 and np.abs(a - 0.5).max() > 0.25
    assert not np.array_equal(a, initial_inputs(8, k, c))
    assert not np.array_equal(a, initial_inputs(7, genome_key(genomes[1]), c))
    assert not np.array_equal(a, initial_inputs(7, k, Condition(0, 6, 0, 0.3, 50)))
    assert (initial_inputs(7, k, Condition(0, 5, 0, 0.0, 1)) == 0.5).all()


def test_sweep_probabilities_equal_the_kernel_episodes(genomes):
    r = Sweeper(genomes, seed=1)
    levels = (0.0, 0.2)
    p = sweep_default(r, 1, levels, episodes=40)
    x0 = initial_inputs(1, genome_key(genomes[1]), Condition(1, 0, 0, 0.2, 40))
    res = evaluate_episodes(genomes, np.full(40, 1), 0, 0, x0)
    assert np.allclose(p[1], np.bincount(res.judgment, minlength=3) / 40)
    assert np.allclose(p.sum(axis=1), 1.0)


@pytest.fixture(scope="module")
def pool_runner_factory(tmp_path_factory):
    """Runners on a real pool: a PoolServer with N local worker processes."""
    from coordinator.pool.session import PoolSettings, Transport, open_pool

    opened = []

    def make(genomes, workers, seed=1):
        cm = open_pool(Transport(PoolSettings(workers=workers)), f"sweep-test-{workers}-{len(opened)}")
        server = cm.__enter__()
        opened.append(cm)
        return Sweeper(genomes, seed=seed, server=server)

    yield make
    for cm in opened:
        cm.__exit__(None, None, None)


def test_pool_sweep_equals_in_process_whatever_the_workers(genomes, pool_runner_factory):
    levels = (0.0, 0.3)
    local = Sweeper(genomes, seed=1)
    want_single = sweep_single(local, 1, levels, episodes=6)
    want_t3 = sweep_task3(local, 0, (0.0,), episodes=1)
    want_basin = sweep_basin(local, 1, 3, 20, 10, (2, 5), grid=9)["judgment"]
    for workers in (1, 2):
        pool = pool_runner_factory(genomes, workers)
        assert np.array_equal(sweep_single(pool, 1, levels, episodes=6), want_single)
        assert np.array_equal(sweep_task3(pool, 0, (0.0,), episodes=1), want_t3)
        assert np.array_equal(sweep_basin(pool, 1, 3, 20, 10, (2, 5), grid=9)["judgment"], want_basin)
        assert pool.client.server.queue.stats.items >= 3  # it really went through the pool


def test_interrupted_sweep_reuses_what_was_computed(genomes, tmp_path, monkeypatch):
    conds = [Condition(1, p, 0, 0.2, 20) for p in range(1, 11)]
    first = Sweeper(genomes, seed=2, cache_dir=tmp_path)
    want = first.judgments(conds)
    assert first.episodes_run == 200
    # lose two conditions (as if the sweep had stopped before them)
    files = sorted(tmp_path.rglob("*.npz"))
    assert len(files) == 10
    for f in files[:2]:
        f.unlink()
    again = Sweeper(genomes, seed=2, cache_dir=tmp_path)
    got = again.judgments(conds)
    assert again.episodes_run == 40
    assert all(np.array_equal(a, b) for a, b in zip(want, got))
    # a cache of another seed is not used
    other = Sweeper(genomes, seed=3, cache_dir=tmp_path)
    other.judgments(conds[:1])
    assert other.episodes_run == 20


def test_probabilities_count_judgments():
    p = probabilities([np.array([0, 1, 1, 2], np.int8), np.array([2], np.int8)])
    assert np.allclose(p, [[0.25, 0.5, 0.25], [0, 0, 1]])


@pytest.fixture(scope="module")
def analyzed(tmp_path_factory):
    """A short GA run, analysed through the pool (small sweeps)."""
    tmp = tmp_path_factory.mktemp("an")
    ps = Procs(tmp)
    try:
        c = ps.coordinator(tmp / "runs", "--name", "a", "--seed", "2", "--population", "60", "--generations", "12",
                           "--workers", "2")
        assert c.wait() == 0, c.stderr()
        a = ps.start(["-m", "coordinator", "analyze", str(tmp / "runs" / "a-2"), "--episodes", "4",
                      "--levels", "0,0.25,0.5", "--grid", "7", "--quiet", "--workers", "2"], "analyze")
        assert a.wait(600) == 0, a.stderr()
    finally:
        ps.close()
    return tmp / "runs" / "a-2" / "analysis"


def test_analyze_writes_every_figure_and_table(analyzed):
    for n in (3, 4, 5, 6, 7, 8, 9):
        pngs = list(analyzed.glob(f"fig{n}_*.png"))
        assert pngs and pngs[0].stat().st_size > 5000, f"figure {n} missing"
        assert list(analyzed.glob(f"fig{n}_*.svg"))
    rows = (analyzed / "default.csv").read_text().splitlines()
    assert rows[0] == "agent,noise,p_none,p_left,p_right" and len(rows) == 1 + 2 * 3
    for line in rows[1:]:
        assert abs(sum(float(v) for v in line.split(",")[2:]) - 1.0) < 1e-9
    z = np.load(analyzed / "task3.npz")
    assert z["p_0"].shape == (3, 30, 30, 3)


def test_report_loads_every_figure_in_headless_chromium(analyzed, tmp_path):
    html = (analyzed / "report.html").read_text()
    n_img = len(re.findall(r"<img ", html))
    assert n_img == 7 and "http://" not in html and "https://" not in html
    assert images_loaded_in_chromium(analyzed / "report.html", tmp_path) == (n_img, n_img)
    settings = json.loads((analyzed / "analysis.json").read_text())  # the page says what it was computed in
    assert settings["maze"]["name"] in html and f"t_max {settings['model']['t_max']}" in html


def test_a_run_is_analysed_in_its_own_maze_and_parameters(tmp_path):
    """Regression: the analysis once judged every run in the default maze.  A run evolved in a
    mirrored maze (left and right ends swapped) with t_max 300 is analysed there: its sweep
    judgments and its traces are the reference episodes of that maze with that t_max."""
    import reference as ref

    from common.model.genome import load_genome
    from common.model.maze import builtin_maze, format_maze
    from coordinator.analysis.commands import traces_of
    from coordinator.ga.rundir import RunDir

    maze_file = tmp_path / "mirrored.maze"
    maze_file.write_text(format_maze(builtin_maze()).translate(str.maketrans("<>", "><")))
    ps = Procs(tmp_path)
    try:
        c = ps.coordinator(tmp_path / "runs", "--name", "mirror", "--seed", "3", "--population", "60",
                           "--generations", "8", "--t-max", "300", "--maze", str(maze_file), "--workers", "1")
        assert c.wait() == 0, c.stderr()
        s = ps.start(["-m", "coordinator", "sweep", "single", "--run", str(tmp_path / "runs" / "mirror-3"),
                      "--levels", "0", "--in-process", "--quiet", "--out", str(tmp_path / "an")], "sweep")
        assert s.wait(300) == 0, s.stderr()
    finally:
        ps.close()
    settings = json.loads((tmp_path / "an" / "analysis.json").read_text())
    assert settings["model"]["t_max"] == 300 and settings["maze"]["name"] == "mirrored.maze"
    mirrored = dict(left_ends=ref.DEFAULT_RIGHT_ENDS, right_ends=ref.DEFAULT_LEFT_ENDS, T=300)
    rows = [r.split(",") for r in (tmp_path / "an" / "single.csv").read_text().splitlines()[1:]]
    run = tmp_path / "runs" / "mirror-3"
    genomes = {"Agent 1 (gen 1)": load_genome(run / "best" / "gen_00001.npz"),
               "Agent 2 (gen 8)": load_genome(run / "best" / "gen_00008.npz")}
    assert {r[0] for r in rows} == set(genomes) and len(rows) == 2 * 2 * 30
    differ = 0
    for agent, task, _, pos, *p in rows:
        left, right = (int(pos), None) if task == "1" else (None, int(pos))
        want = ref.run_episode(genomes[agent], left, right, **mirrored)["judgment"]
        assert float(p[("none", "left", "right").index(want)]) == 1.0, (agent, task, pos)
        differ += want != ref.run_episode(genomes[agent], left, right, T=300)["judgment"]
    assert differ > 0, "the mirrored maze judged like the default one: the test proves nothing"
    rd = RunDir.open(run)
    for agent, conds in traces_of(genomes, rd.spec.maze.load(), rd.spec.model).items():
        for label, t in conds.items():
            cells = {k: v for k, v in t["token_cells"].items()}
            left = cells["L"][1][0] - 4 if cells["L"] else None
            right = cells["R"][0][0] - 4 if cells["R"] else None
            assert t["judgment"] == ref.run_episode(genomes[agent], left, right, **mirrored)["judgment"], label


def test_each_basins_progress_line_names_its_tokens_and_agent():
    """`analyze` sweeps several basins of one agent: each progress line says which."""
    genomes = random_genomes(np.random.default_rng(0), 1)
    shown = []
    r = Sweeper(genomes, seed=1, progress=lambda label, done, n: shown.append(label), names=["Agent 1 (gen 2)"])
    sweep_basin(r, 0, 3, 25, 30, grid=3)
    sweep_basin(r, 0, 1, 9, 0, grid=3)
    assert set(shown) == {"basin L=25 R=30, Agent 1 (gen 2)", "basin task 1 at 9, Agent 1 (gen 2)"}
