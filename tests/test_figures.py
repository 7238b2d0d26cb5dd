"""Figures and report: every figure writes non-empty PNG + SVG, choice_curve is exact, and the
report is one self-contained HTML page."""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from coordinator.analysis import figures as F
from coordinator.analysis.report import write_report

LEVELS = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
AGENTS = ("Agent 1", "Agent 2")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _probs(rng, *shape):
    a = rng.random(shape + (3,)) + 1e-3
    return a / a.sum(axis=-1, keepdims=True)


def _check_written(paths, stem):
    names = sorted(p.name for p in paths)
    assert names == sorted([f"{stem}.png", f"{stem}.svg"])
    for p in paths:
        assert p.is_file() and p.stat().st_size > 1000, p
    png = next(p for p in paths if p.suffix == ".png")
    assert png.read_bytes()[:8] == PNG_MAGIC
    svg = next(p for p in paths if p.suffix == ".svg")
    assert "<svg" in svg.read_text(encoding="utf-8")[:2000]


def _grid():
    """A small T-maze: arms on rows 1..2, stem columns 4..6."""
    g = np.ones((16, 11), dtype=np.uint8)
    g[1:3, 1:10] = 0
    g[3:15, 4:7] = 0
    return g


def _trace(n_steps, side, tokens):
    pos = [[14, 5]]
    for _ in range(12):
        pos.append([pos[-1][0] - 1, 5])
    for _ in range(4):
        pos.append([pos[-1][0], pos[-1][1] + (1 if side == "right" else -1)])
    t = np.linspace(0, 1, n_steps)
    motor = np.stack([0.6 + 0.3 * np.sin(8 * t), 0.2 + 0.1 * t, t], axis=1)
    return {"positions": pos, "motor": motor.tolist(), "judgment": side,
            "token_cells": tokens}


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1234)


# ----------------------------------------------------------------------------- every figure

def test_fig3_history(tmp_path, rng):
    g = np.arange(1, 51)
    h = {"generation": g, "best_task1": np.minimum(g * 30, 1500.0),
         "best_task2": np.minimum(g * 20, 1500.0), "best_task3": g * 10.0 - 100,
         "mean_total": g * 15.0 - 300}
    h["best_total"] = h["best_task1"] + h["best_task2"] + h["best_task3"]
    _check_written(F.fig3_history(h, tmp_path, agents={"Agent 1": 10, "Agent 2": 50}),
                   "fig3_history")
    # without the optional series and agent marks, into a directory that does not exist yet
    h2 = {k: v for k, v in h.items() if k != "mean_total"}
    _check_written(F.fig3_history(h2, tmp_path / "new" / "dir", stem="h2"), "h2")


def test_fig4_traces(tmp_path):
    tok_l = {"L": [[8, 4], [8, 5]], "R": []}
    tok_r = {"L": [], "R": [[6, 5], [6, 6]]}
    both = {"L": [[9, 4], [9, 5]], "R": [[9, 5], [9, 6]]}
    conds = {"default": _trace(17, "right", {"L": [], "R": []}),
             "task 1 (L@P)": _trace(17, "left", tok_l),
             "task 2 (R@P)": _trace(17, "right", tok_r),
             "task 3 (L@P, R@Q)": _trace(17, "none", both)}
    traces = {"Agent 1": conds, "Agent 2": dict(list(conds.items())[:2])}  # a missing condition
    _check_written(F.fig4_traces(traces, _grid(), tmp_path), "fig4_traces")
    _check_written(F.fig4_traces({"Agent 1": conds}, _grid(), tmp_path, stem="one"), "one")


def test_fig5_default(tmp_path, rng):
    p = {a: _probs(rng, len(LEVELS)) for a in AGENTS}
    _check_written(F.fig5_default(p, LEVELS, tmp_path), "fig5_default")
    _check_written(F.fig5_default({"Agent 1": p["Agent 1"]}, LEVELS, tmp_path, stem="s"), "s")


def test_fig6_single(tmp_path, rng):
    p = {a: _probs(rng, 2, len(LEVELS), 30) for a in AGENTS}
    _check_written(F.fig6_single(p, LEVELS, tmp_path), "fig6_single")
    one = {"Agent 1": p["Agent 1"][:, :1]}  # noise 0 only
    _check_written(F.fig6_single(one, LEVELS[:1], tmp_path, stem="noiseless"), "noiseless")


def test_fig7_task3(tmp_path, rng):
    p = {a: _probs(rng, len(LEVELS), 30, 30) for a in AGENTS}
    p["Agent 2"][2, 3, 3] = np.nan  # a missing cell is drawn, not an error
    _check_written(F.fig7_task3(p, LEVELS, tmp_path), "fig7_task3")
    _check_written(F.fig7_task3({"Agent 1": p["Agent 1"]}, LEVELS, tmp_path, stem="lvl2",
                                noisy_level_index=2), "lvl2")


def test_fig9_choice(tmp_path, rng):
    p = {a: _probs(rng, len(LEVELS), 30, 30) for a in AGENTS}
    _check_written(F.fig9_choice(p, LEVELS, tmp_path), "fig9_choice")
    _check_written(F.fig9_choice({"A": p["Agent 1"]}, LEVELS, tmp_path, stem="one"), "one")


def test_fig8_basins(tmp_path, rng):
    e = np.linspace(-0.5, 0.5, 21)
    e2 = np.linspace(-0.5, 0.5, 11)
    basins = [{"title": f"Agent 1, task {k}", "e1": e, "e2": e2,
               "judgment": rng.integers(0, 3, size=(len(e2), len(e))), "inputs": (k, k + 1)}
              for k in range(1, 6)]
    _check_written(F.fig8_basins(basins, tmp_path), "fig8_basins")
    _check_written(F.fig8_basins(basins[:1], tmp_path, stem="single"), "single")
    with pytest.raises(ValueError):
        F.fig8_basins([dict(basins[0], judgment=np.zeros((3, 3), int))], tmp_path, stem="bad")


# ----------------------------------------------------------------------------- choice_curve

def test_choice_curve_step():
    n = 30
    iL, iR = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    p = np.zeros((2, n, n, 3))
    right = iR > iL  # P(right) = 1 iff Position(R) > Position(L)
    p[0, ..., 2] = right
    p[0, ..., 1] = ~right
    p[1, ..., 2] = 0.25  # a constant level
    p[1, ..., 0] = 0.75
    d, pr = F.choice_curve(p)
    assert d.shape == (59,) and pr.shape == (2, 59)
    np.testing.assert_array_equal(d, np.arange(-29, 30))
    np.testing.assert_array_equal(pr[0], (d > 0).astype(float))
    np.testing.assert_allclose(pr[1], 0.25)


def test_choice_curve_weighting():
    # 3 Positions: d = iR - iL; pairs per d: -2:1, -1:2, 0:3, 1:2, 2:1
    pr_in = np.array([[0.1, 0.2, 0.3],
                      [0.4, 0.5, 0.6],
                      [0.7, 0.8, 0.9]])  # [iL, iR]
    p = np.zeros((1, 3, 3, 3))
    p[0, ..., 2] = pr_in
    p[0, ..., 0] = 1 - pr_in
    d, pr = F.choice_curve(p)
    np.testing.assert_array_equal(d, [-2, -1, 0, 1, 2])
    expected = [0.7,                      # (iL=2, iR=0)
                (0.4 + 0.8) / 2,          # (1,0), (2,1)
                (0.1 + 0.5 + 0.9) / 3,    # diagonal
                (0.2 + 0.6) / 2,          # (0,1), (1,2)
                0.3]                      # (0,2)
    np.testing.assert_allclose(pr[0], expected)
    # position index [iL, iR] is not symmetric: transposing swaps the sign of d
    _, prt = F.choice_curve(np.swapaxes(p, 1, 2))
    np.testing.assert_allclose(prt[0], expected[::-1])
    # NaN entries are skipped, an all-NaN d gives NaN
    p[0, 2, 0, 2] = np.nan
    p[0, 1, 0, 2] = np.nan
    _, prn = F.choice_curve(p)
    assert np.isnan(prn[0, 0])
    np.testing.assert_allclose(prn[0, 1:], [0.8] + expected[2:])


# ----------------------------------------------------------------------------- report

def test_write_report(tmp_path, rng):
    figdir = tmp_path / "figs"
    paths = F.fig5_default({a: _probs(rng, len(LEVELS)) for a in AGENTS}, LEVELS, figdir)
    paths += F.fig9_choice({"Agent 1": _probs(rng, len(LEVELS), 30, 30)}, LEVELS, figdir)
    pngs = [p for p in paths if p.suffix == ".png"]
    svg9 = next(p for p in paths if p.name == "fig9_choice.svg")
    figures = [("Fig. 5 <default> & noise", pngs[0]), ("Fig. 9 choice curve", svg9)]
    numbers = [("P(right), Agent 1, ε = 0", "1.000"), ("best total score <gen 1500>", "4321 & more")]
    out = write_report(tmp_path / "report", figures, numbers, title="T-maze <reproduction>",
                       notes="First paragraph.\n\nSecond & last.")
    assert out == tmp_path / "report" / "report.html"
    page = out.read_text(encoding="utf-8")
    assert page.lstrip().lower().startswith("<!doctype html>")
    imgs = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(imgs) == len(figures) == page.count("<img ")
    # the page decodes back to the same PNG bytes (the SVG entry embeds its PNG sibling)
    assert base64.b64decode(imgs[0]) == pngs[0].read_bytes()
    assert base64.b64decode(imgs[1]) == (figdir / "fig9_choice.png").read_bytes()
    # numbers and text, escaped
    assert "P(right), Agent 1, ε = 0" in page and "1.000" in page
    assert "4321 &amp; more" in page and "&lt;gen 1500&gt;" in page
    assert "<h1>T-maze &lt;reproduction&gt;</h1>" in page
    assert "Fig. 5 &lt;default&gt; &amp; noise" in page and "Second &amp; last." in page
    # self-contained: no external references, no scripts
    assert "http://" not in page and "https://" not in page
    assert not re.search(r'(src|href)\s*=\s*"(?!data:)', page)
    assert "<script" not in page.lower() and "<link" not in page.lower()


# ----------------------------------------------------------------------------- what is drawn

def test_fig3_plots_the_history_and_scales_to_the_best(tmp_path):
    g = np.arange(1, 41)
    h = {"generation": g, "best_task1": np.minimum(g * 40.0, 1500), "best_task2": np.minimum(g * 30.0, 1500),
         "best_task3": np.minimum(g * 20.0, 1500), "mean_total": np.where(g < 5, -40000.0, 3000.0)}
    h["best_total"] = h["best_task1"] + h["best_task2"] + h["best_task3"]
    with F.kept() as figs:
        F.fig3_history(h, tmp_path)
    ax = figs[0].axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    np.testing.assert_array_equal(lines["total"].get_ydata(), h["best_total"])
    np.testing.assert_array_equal(lines["task 2 (token R)"].get_ydata(), h["best_task2"])
    lo, hi = ax.get_ylim()
    assert lo <= 0 and hi >= h["best_total"].max() and lo > -1000  # the -40000 of the mean does not squash the scores
    assert ax.get_xlim() == (1.0, 40.0)


def test_fig4_draws_each_trajectory(tmp_path):
    tr = _trace(17, "left", {"L": [[8, 4], [8, 5]], "R": []})
    with F.kept() as figs:
        F.fig4_traces({"Agent 1": {"task 1": tr}}, _grid(), tmp_path)
    maze_ax, motor_ax = figs[0].axes[:2]
    path = np.asarray(tr["positions"])
    np.testing.assert_array_equal(maze_ax.lines[0].get_xdata(), path[:, 1])
    np.testing.assert_array_equal(maze_ax.lines[0].get_ydata(), path[:, 0])
    np.testing.assert_allclose(motor_ax.lines[1].get_ydata(), np.asarray(tr["motor"])[:, 1])  # output "left"
    assert motor_ax.get_ylim() == (0.0, 1.0)


def test_fig5_plots_each_agents_probabilities_against_noise(tmp_path, rng):
    p = {a: _probs(rng, len(LEVELS)) for a in AGENTS}
    with F.kept() as figs:
        F.fig5_default(p, LEVELS, tmp_path)
    ax = figs[0].axes[0]
    for i, a in enumerate(AGENTS):  # three lines per agent: none, left, right
        for j in range(3):
            np.testing.assert_array_equal(ax.lines[3 * i + j].get_xdata(), LEVELS)
            np.testing.assert_array_equal(ax.lines[3 * i + j].get_ydata(), p[a][:, j])
    assert ax.get_ylim() == (-0.02, 1.02)


def test_fig6_bars_and_curves_are_the_probabilities(tmp_path, rng):
    p = {"Agent 1": _probs(rng, 2, len(LEVELS), 12)}  # a maze of 12 Positions
    with F.kept() as figs:
        F.fig6_single(p, LEVELS, tmp_path)
    top1, bottom1, top2 = figs[0].axes[:3]
    heights = np.array([r.get_height() for r in top1.patches])
    np.testing.assert_allclose(heights[:12], p["Agent 1"][0, 0, :, 1])  # P(left), task 1, no noise
    np.testing.assert_allclose(heights[12:24], p["Agent 1"][0, 0, :, 2])
    for k in range(1, len(LEVELS)):  # one curve of P(correct) = P(left) per noisy level
        np.testing.assert_allclose(bottom1.lines[k].get_ydata(), p["Agent 1"][0, k, :, 1])
    assert bottom1.get_xlim() == (0.3, 12.7)
    np.testing.assert_allclose([r.get_height() for r in top2.patches][12:24], p["Agent 1"][1, 0, :, 2])


def test_fig7_maps_are_the_task3_probabilities(tmp_path, rng):
    p = {"Agent 1": _probs(rng, len(LEVELS), 30, 30)}
    with F.kept() as figs:
        F.fig7_task3(p, LEVELS, tmp_path)
    axes = [ax for ax in figs[0].axes if ax.images]
    # per judgment (left, right, none): the noiseless map, then the noisiest; rows are Position R
    np.testing.assert_array_equal(axes[0].images[0].get_array(), p["Agent 1"][0, :, :, 1].T)
    np.testing.assert_array_equal(axes[1].images[0].get_array(), p["Agent 1"][-1, :, :, 1].T)
    np.testing.assert_array_equal(axes[2].images[0].get_array(), p["Agent 1"][0, :, :, 2].T)
    assert axes[0].images[0].get_extent() == [0.5, 30.5, 0.5, 30.5]


def test_fig8_shows_each_basin(tmp_path, rng):
    e = np.linspace(-0.5, 0.5, 9)
    basins = [{"title": f"b{k}", "e1": e, "e2": e, "judgment": rng.integers(0, 3, (9, 9)), "inputs": (0, 1)}
              for k in range(3)]
    with F.kept() as figs:
        F.fig8_basins(basins, tmp_path)
    for k, b in enumerate(basins):
        ax = figs[0].axes[k]
        np.testing.assert_array_equal(ax.images[0].get_array(), b["judgment"])
        assert ax.get_xlim() == (-0.5, 0.5) and ax.get_title() == f"b{k}"


def test_fig9_plots_the_choice_curve(tmp_path, rng):
    p = {"Agent 1": _probs(rng, len(LEVELS), 30, 30)}
    d, pr = F.choice_curve(p["Agent 1"])
    with F.kept() as figs:
        F.fig9_choice(p, LEVELS, tmp_path)
    top, bottom = figs[0].axes[0], figs[0].axes[1]
    curve = [ln for ln in top.lines if len(ln.get_xdata()) == len(d)][0]
    np.testing.assert_array_equal(curve.get_xdata(), d)
    np.testing.assert_allclose(curve.get_ydata(), pr[0])
    noisy = [ln for ln in bottom.lines if len(ln.get_xdata()) == len(d)][1:]  # after the dashed reference
    assert len(noisy) == len(LEVELS) - 1
    np.testing.assert_allclose(noisy[-1].get_ydata(), pr[-1])
    assert top.get_xlim() == (-29.5, 29.5) and top.get_ylim() == (-0.03, 1.03)


# ----------------------------------------------------------------------------- what a person sees

def texts_outside(fig) -> list[str]:
    """The texts a reader sees (titles, axis labels, the tick labels of ticks within the axes'
    limits, annotations, legend entries) that are not wholly inside the figure: clipped in the PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)  # the raster the PNG is made of
    canvas.draw()
    renderer = canvas.get_renderer()
    texts = list(fig.texts)
    for lg in fig.legends:
        texts += lg.get_texts()
    for ax in fig.axes:
        texts += [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
        for ticks, labels, (lo, hi) in ((ax.get_xticks(), ax.get_xticklabels(), sorted(ax.get_xlim())),
                                        (ax.get_yticks(), ax.get_yticklabels(), sorted(ax.get_ylim()))):
            texts += [lab for t, lab in zip(ticks, labels) if lo - 1e-9 <= t <= hi + 1e-9]
    w, h = fig.bbox.width, fig.bbox.height
    out = []
    for t in texts:
        if not t.get_visible() or not t.get_text().strip():
            continue
        bb = t.get_window_extent(renderer)
        if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > w + 1 or bb.y1 > h + 1:
            out.append(t.get_text())
    return out


def test_fig3_shows_every_label_and_its_legend_covers_no_data(tmp_path):
    """A run's history with both agents marked, the second at the last generation: every text
    inside the figure, each agent named once, and the legend outside the axes."""
    g = np.arange(1, 1501)
    h = {"generation": g, "best_task1": np.full(1500, 1500.0), "best_task2": np.where(g < 1100, 500.0, 1500.0),
         "best_task3": np.full(1500, 1500.0), "mean_total": np.where(g < 5, -40000.0, 3400.0)}
    h["best_total"] = h["best_task1"] + h["best_task2"] + h["best_task3"]
    with F.kept() as figs:
        F.fig3_history(h, tmp_path, agents={"Agent 1 (gen 100)": 100, "Agent 2 (gen 1500)": 1500})
    fig = figs[0]
    assert texts_outside(fig) == []
    ax = fig.axes[0]
    notes = [t.get_text() for t in ax.texts]
    assert notes == ["Agent 1 (gen 100)", "Agent 2 (gen 1500)"]
    renderer = fig.canvas.get_renderer()  # texts_outside drew it on an Agg canvas
    (legend,) = fig.legends
    assert not legend.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
    task1, task3 = (next(ln for ln in ax.lines if ln.get_label().startswith(k)) for k in ("task 1", "task 3"))
    assert task3.get_linewidth() > task1.get_linewidth() and task3.get_zorder() <= task1.get_zorder()


@pytest.mark.parametrize("cells", [1, 6])
def test_a_studys_claim_figures_show_every_label_whole(tmp_path, cells):
    """The claims matrix and the forest, for one cell and for several: no text clipped, labels
    cut only at a word, the ink of a cell readable on its colour."""
    from coordinator.study import report as R
    from coordinator.study.claims import AGENT1_CLAIMS, IDS, verdict, wilson
    from coordinator.study.spec import parse_study

    study = parse_study({"name": "s", "seeds": [1, 2], "cell": [{"name": f"cell-{k}"} for k in range(cells)]})
    rng = np.random.default_rng(cells)
    table = []
    for c in study.cells:
        for cid, rule in R.claim_columns(study):
            k = int(rng.integers(0, 3))
            lo, hi = wilson(k, 2)
            table.append([c.name, cid, rule, k, 2, f"{k / 2:.3f}", f"{lo:.3f}", f"{hi:.3f}", verdict(k, 2)])
    with F.kept() as figs:
        R._matrix(study, table, tmp_path)
        R._forest(study, table, tmp_path)
    for fig in figs:
        assert texts_outside(fig) == []
    labels = [t.get_text() for t in figs[0].axes[0].get_yticklabels()]
    assert len(labels) == len(IDS) + len(AGENT1_CLAIMS)
    for label in labels:
        body = label.split(" ", 1)[1].split(" [")[0]
        assert not body.endswith("\u2026") or body[:-1] == body[:-1].rstrip() and " " not in body[-2:]
    assert R._ink((1.0, 1.0, 0.75, 1)) == "black" and R._ink((0.65, 0.0, 0.15, 1)) == "white"
