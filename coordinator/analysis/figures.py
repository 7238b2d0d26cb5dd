"""The paper's figures (Figs. 3-9 of Nakajima, "Dynamics Underneath Symbols") from analysis numbers.

Pure plotting: every `fig*` function takes numbers already computed elsewhere, draws them with
matplotlib's non-interactive "Agg" backend, saves `<stem>.png` (dpi 120) and `<stem>.svg` in
`out_dir` (created if needed), closes its figure and returns the list of paths written.

Conventions shared by every figure:
- judgments are coded 0 = none, 1 = left, 2 = right; probability arrays have a last axis of
  size 3 in that order (P(none), P(left), P(right));
- colours: left = blue, right = red, none = grey (tokens L / R and motor outputs left / right too);
- agents are an ordered dict label -> data ("Agent 1", "Agent 2", ...), drawn side by side
  as panel groups (a), (b), ...;
- Positions run 1..30, Position 1 nearest the crotch of the T; the agent starts at the bottom of
  the stem, so it meets the token with the LARGER Position first.
"""
from __future__ import annotations

import string
import textwrap
from contextlib import contextmanager
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import colors as mcolors  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from common.model.constants import JUDGMENTS as JUDGMENT_NAMES  # noqa: E402
from common.model.constants import LEFT, NONE, RIGHT  # noqa: E402

__all__ = [
    "COLORS", "JUDGMENT_NAMES", "choice_curve", "fig3_history", "fig4_traces", "fig5_default",
    "fig6_single", "fig7_task3", "fig8_basins", "fig9_choice", "kept", "save_figure",
]

# ----------------------------------------------------------------------------- palette / style

COLORS = {
    "left": "#1f5fbf",     # blue
    "right": "#d62728",    # red
    "none": "#8c8c8c",     # grey
    "forward": "#222222",  # motor output "forward"
    "task3": "#7b3fa0",    # both tokens: purple (between blue and red)
    "total": "#111111",
    "path": "#ff8c00",     # trajectory in the maze
    "wall": "#3a3a3a",
    "floor": "#ffffff",
}
JUDGMENT_COLORS = (COLORS["none"], COLORS["left"], COLORS["right"])
AGENT_STYLES = (("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."), ("v", "-"), ("P", "--"))
LEVEL_CMAP = "viridis"
DPI = 120

STYLE = {
    "font.size": 9,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": False,
    "svg.fonttype": "none",
    "figure.dpi": DPI,
}


def _panel_letter(i: int) -> str:
    return f"({string.ascii_lowercase[i]})" if i < 26 else f"({i + 1})"


def _agent_heading(i: int, label: str) -> str:
    return f"{_panel_letter(i)} {label}"


_KEPT: list | None = None


@contextmanager
def kept():
    """Figures saved inside this block stay open and are collected in the list it yields, so a
    reader (a test) can check what they show: the numbers plotted and the axes' ranges."""
    global _KEPT
    outer, _KEPT = _KEPT, []
    try:
        yield _KEPT
    finally:
        for fig in _KEPT:
            plt.close(fig)
        _KEPT = outer


def save_figure(fig, out_dir: Path, stem: str) -> list[Path]:
    """Save `fig` as `<stem>.png` and `<stem>.svg` in `out_dir`, close it, return both paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.svg"]
    try:
        fig.savefig(paths[0], dpi=DPI, metadata={"Software": None})
        fig.savefig(paths[1], metadata={"Date": None})
    finally:
        if _KEPT is None:
            plt.close(fig)
        else:
            _KEPT.append(fig)
    return paths


def _agents(data: Mapping) -> list[tuple[str, object]]:
    items = list(data.items())
    if not items:
        raise ValueError("need at least one agent")
    return [(str(k), v) for k, v in items]


def _levels(levels) -> np.ndarray:
    lv = np.asarray(levels, dtype=float).reshape(-1)
    if lv.size == 0:
        raise ValueError("need at least one noise level")
    return lv


def _probs(p, shape_tail: tuple, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.shape[-1] != 3:
        raise ValueError(f"{what}: last axis must be (P(none), P(left), P(right)), got {a.shape}")
    if shape_tail and a.shape[-len(shape_tail):] != shape_tail:
        raise ValueError(f"{what}: expected shape (..., {shape_tail}), got {a.shape}")
    return a


def _level_norm(levels: np.ndarray):
    noisy = levels[levels > 0]
    lo = float(noisy.min()) if noisy.size else 0.0
    hi = float(noisy.max()) if noisy.size else 1.0
    if hi <= lo:
        lo, hi = lo - 0.05, hi + 0.05
    return mcolors.Normalize(vmin=lo, vmax=hi), plt.get_cmap(LEVEL_CMAP)


def _fmt_level(e: float) -> str:
    return f"{e:g}"


def _suptitle(fig, text: str, fontsize: float = 10.5) -> None:
    """Figure title wrapped to the figure's width."""
    width_pt = fig.get_figwidth() * 72
    per_line = max(20, int(width_pt / (0.56 * fontsize)))
    lines = []
    for part in text.split("\n"):
        lines += textwrap.wrap(part, per_line) or [""]
    fig.suptitle("\n".join(lines), fontsize=fontsize)


# ----------------------------------------------------------------------------- Fig. 3

def fig3_history(history: Mapping[str, np.ndarray], out_dir: Path, stem: str = "fig3_history",
                 agents: Mapping[str, int] | None = None) -> list[Path]:
    """Score of the best individual of each generation: task 1, task 2, task 3 and total.

    history: "generation", "best_task1", "best_task2", "best_task3", "best_total" and optionally
    "mean_total" / "median_total" (drawn dashed / dotted). agents: label -> generation, marked by
    vertical lines (e.g. {"Agent 1": 100, "Agent 2": 1500}).
    """
    gen = np.asarray(history["generation"], dtype=float)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
        series = [
            ("best_task1", "task 1 (token L)", COLORS["left"], "-", 1.3),
            ("best_task2", "task 2 (token R)", COLORS["right"], "-", 1.3),
            ("best_task3", "task 3 (tokens L and R)", COLORS["task3"], "-", 1.3),
            ("best_total", "total", COLORS["total"], "-", 2.0),
            ("mean_total", "population mean of total", COLORS["total"], "--", 1.0),
            ("median_total", "population median of total", COLORS["none"], ":", 1.2),
        ]
        for key, label, color, ls, lw in series:
            if key in history and history[key] is not None:
                y = np.asarray(history[key], dtype=float)
                ax.plot(gen, y, color=color, ls=ls, lw=lw, label=label,
                        alpha=0.85 if key.startswith("mean") or key.startswith("median") else 1.0)
        if agents:
            for i, (label, g) in enumerate(agents.items()):
                ax.axvline(g, color="#555555", lw=0.9, ls=(0, (4, 3)), zorder=0)
                ax.annotate(f"{label}\n(gen. {g})", xy=(g, 1.0), xycoords=("data", "axes fraction"),
                            xytext=(3, -3), textcoords="offset points", ha="left", va="top",
                            fontsize=8, color="#333333")
        ax.axhline(0, color="#bbbbbb", lw=0.6, zorder=0)
        # scale to the best individual's scores: the population mean of the first
        # generations (mostly crashing agents, tens of thousands below zero) would squash them
        best = [np.asarray(history[k], dtype=float) for k in ("best_task1", "best_task2", "best_task3", "best_total")
                if k in history and history[k] is not None and len(history[k])]
        if best:
            lo = min(0.0, min(float(b.min()) for b in best))
            hi = max(float(b.max()) for b in best)
            pad = 0.06 * max(hi - lo, 1.0)
            ax.set_ylim(lo - pad, hi + 2.5 * pad)
        if gen.size:
            ax.set_xlim(gen.min(), max(gen.max(), gen.min() + 1))
        ax.set_xlabel("generation")
        ax.set_ylabel("score of the best individual (points)")
        ax.set_title("Fig. 3  Score of the best individual in each generation")
        ax.legend(loc="lower right", frameon=False, ncol=2)
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 4

def _judgment_name(j) -> str:
    if isinstance(j, (int, np.integer)):
        return JUDGMENT_NAMES[int(j)] if 0 <= int(j) < 3 else str(j)
    return str(j)


def _draw_maze(ax, grid: np.ndarray, trace: Mapping) -> None:
    h, w = grid.shape
    img = np.ones((h, w, 3))
    img[grid.astype(bool)] = mcolors.to_rgb(COLORS["wall"])
    tok = trace.get("token_cells") or {}
    for name, color in (("L", COLORS["left"]), ("R", COLORS["right"])):
        for r, c in tok.get(name, []) or []:
            img[int(r), int(c)] = mcolors.to_rgb(color)
    both = {tuple(map(int, c)) for c in tok.get("L", []) or []} & \
        {tuple(map(int, c)) for c in tok.get("R", []) or []}
    for r, c in both:
        img[r, c] = mcolors.to_rgb(COLORS["task3"])
    ax.imshow(img, interpolation="nearest", origin="upper", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    pos = np.asarray(trace.get("positions", []), dtype=float).reshape(-1, 2)
    for name, color in (("L", COLORS["left"]), ("R", COLORS["right"])):
        for r, c in tok.get(name, []) or []:
            shared = (int(r), int(c)) in both
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, edgecolor="none", zorder=3,
                                   facecolor=COLORS["task3"] if shared else color))
    if len(pos):
        ax.plot(pos[:, 1], pos[:, 0], color=COLORS["path"], lw=0.9, solid_joinstyle="round",
                zorder=2)
        ax.plot(pos[0, 1], pos[0, 0], "o", zorder=4, ms=3.5, mfc="white", mec=COLORS["path"], mew=1.0)
        ax.plot(pos[-1, 1], pos[-1, 0], "*", zorder=4, ms=6, color=COLORS["path"], mec="black", mew=0.4)
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(True)
        s.set_linewidth(0.6)


def _draw_motor(ax, trace: Mapping) -> None:
    m = np.asarray(trace.get("motor", []), dtype=float).reshape(-1, 3)
    t = np.arange(1, len(m) + 1)
    for k, (name, color) in enumerate((("forward", COLORS["forward"]), ("left", COLORS["left"]),
                                       ("right", COLORS["right"]))):
        ax.plot(t, m[:, k], color=color, lw=1.0, label=name)
    ax.set_ylim(0, 1)
    ax.set_xlim(0, max(len(m), 1) + 1)
    ax.set_ylabel("motor output")
    ax.set_yticks([0, 0.5, 1])


def fig4_traces(traces: Mapping[str, Mapping[str, Mapping]], grid: np.ndarray, out_dir: Path,
                stem: str = "fig4_traces") -> list[Path]:
    """Typical behaviours: per agent (column group) and condition (row), the trajectory in the
    T-maze (left panel) and the three motor outputs over time steps (right panel)."""
    grid = np.asarray(grid)
    agents = _agents(traces)
    conditions: list[str] = []
    for _, conds in agents:
        for c in conds:
            if c not in conditions:
                conditions.append(c)
    n_rows, n_ag = max(len(conditions), 1), len(agents)
    h, w = grid.shape
    row_h = 2.5
    maze_w = (row_h - 0.3) * w / h  # inches for the maze filling a row
    width_ratios = []
    for a in range(n_ag):
        width_ratios += [maze_w, 3.3] + ([0.35] if a < n_ag - 1 else [])
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(sum(width_ratios) + 0.6 * n_ag, row_h * n_rows + 0.9),
                         layout="constrained")
        gs = fig.add_gridspec(n_rows, len(width_ratios), width_ratios=width_ratios)
        for a, (label, conds) in enumerate(agents):
            col = 3 * a
            for r, cond in enumerate(conditions):
                ax_m = fig.add_subplot(gs[r, col])
                ax_o = fig.add_subplot(gs[r, col + 1])
                tr = conds.get(cond)
                if tr is None:
                    ax_m.axis("off")
                    ax_o.axis("off")
                    ax_o.text(0.5, 0.5, "(not run)", ha="center", va="center",
                              transform=ax_o.transAxes, color="#777777")
                    continue
                _draw_maze(ax_m, grid, tr)
                _draw_motor(ax_o, tr)
                extra = []
                if "steps" in tr:
                    extra.append(f"{int(tr['steps'])} steps")
                if "crashes" in tr:
                    nc = int(tr["crashes"])
                    extra.append(f"{nc} crash" + ("" if nc == 1 else "es"))
                jname = _judgment_name(tr.get("judgment", "?"))
                jcol = {"left": COLORS["left"], "right": COLORS["right"]}.get(jname, "#444444")
                ax_o.set_title(f"{cond}", loc="left", fontsize=9)
                ax_o.text(1.0, 1.02, f"judgment: {jname}" + (f" | {', '.join(extra)}" if extra else ""),
                          transform=ax_o.transAxes, ha="right", va="bottom", fontsize=7.5,
                          color=jcol)
                if r == n_rows - 1:
                    ax_o.set_xlabel("time step")
                if r == 0:
                    ax_m.set_title(_agent_heading(a, label), loc="left", fontsize=10,
                                   fontweight="bold", pad=14)
        handles = [Line2D([], [], color=COLORS["forward"], lw=1.2, label="output: forward"),
                   Line2D([], [], color=COLORS["left"], lw=1.2, label="output: left"),
                   Line2D([], [], color=COLORS["right"], lw=1.2, label="output: right"),
                   Patch(color=COLORS["left"], label="token L"),
                   Patch(color=COLORS["right"], label="token R"),
                   Patch(color=COLORS["wall"], label="wall"),
                   Line2D([], [], color=COLORS["path"], lw=1.2, marker="o", mfc="white", ms=4,
                          label="trajectory (o start, * end)")]
        fig.legend(handles=handles, loc="outside lower center", ncol=7 if n_ag > 1 else 3,
                   frameon=False, fontsize=8)
        _suptitle(fig, "Fig. 4  Trajectories in the T-maze and dynamics of the motor outputs")
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 5

def fig5_default(p: Mapping[str, np.ndarray], levels, out_dir: Path,
                 stem: str = "fig5_default") -> list[Path]:
    """Default condition (no tokens): P(right) (bold) and P(left), P(none) (faint) vs noise level."""
    lv = _levels(levels)
    agents = _agents(p)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 3.5), layout="constrained")
        for i, (label, arr) in enumerate(agents):
            a = _probs(arr, (len(lv), 3), f"fig5 {label}")
            marker, ls = AGENT_STYLES[i % len(AGENT_STYLES)]
            for j, alpha, lw, ms in ((NONE, 0.45, 0.9, 3.5), (LEFT, 0.45, 0.9, 3.5),
                                     (RIGHT, 1.0, 1.8, 5.5)):
                ax.plot(lv, a[:, j], color=JUDGMENT_COLORS[j], ls=ls, marker=marker, lw=lw, ms=ms,
                        alpha=alpha, mfc=JUDGMENT_COLORS[j] if j == RIGHT else "white",
                        clip_on=False, zorder=3 if j == RIGHT else 2)
        ax.set_ylim(-0.02, 1.02)
        pad = 0.03 * max(lv.max() - lv.min(), 0.1)
        ax.set_xlim(lv.min() - pad, lv.max() + pad)
        ax.set_xticks(lv)
        ax.set_xticklabels([_fmt_level(e) for e in lv])
        ax.set_xlabel("noise level ε (initial inputs 0.5 + U(−ε, ε))")
        ax.set_ylabel("judgment probability")
        ax.set_title("Fig. 5  Default condition (no tokens)", loc="left")
        h1 = [Line2D([], [], color=JUDGMENT_COLORS[j], lw=lw, alpha=al, label=f"P({JUDGMENT_NAMES[j]})")
              for j, lw, al in ((RIGHT, 1.8, 1), (LEFT, 0.9, 0.45), (NONE, 0.9, 0.45))]
        h2 = [Line2D([], [], color="black", ls=AGENT_STYLES[i % 6][1], marker=AGENT_STYLES[i % 6][0],
                     ms=4.5, label=label) for i, (label, _) in enumerate(agents)]
        leg1 = ax.legend(handles=h1, loc="center left", bbox_to_anchor=(1.01, 0.7), frameon=False,
                         title="judgment")
        ax.add_artist(leg1)
        ax.legend(handles=h2, loc="center left", bbox_to_anchor=(1.01, 0.25), frameon=False,
                  title="agent")
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 6

def _stacked_bars(ax, pos: np.ndarray, a: np.ndarray) -> None:
    """a: (positions, 3). Stack P(left) (bottom), P(right), P(none) (top)."""
    bottom = np.zeros(len(pos))
    for j in (LEFT, RIGHT, NONE):
        ax.bar(pos, a[:, j], bottom=bottom, width=0.85, color=JUDGMENT_COLORS[j],
               edgecolor="white", linewidth=0.3, label=f"P({JUDGMENT_NAMES[j]})")
        bottom = bottom + a[:, j]


def _position_axis(ax, n: int, label: str = "Position of the token") -> None:
    ax.set_xlim(0.3, n + 0.7)
    ticks = [1] + list(range(5, n + 1, 5))
    ax.set_xticks(ticks)
    ax.set_xlabel(label)


def fig6_single(p: Mapping[str, np.ndarray], levels, out_dir: Path,
                stem: str = "fig6_single") -> list[Path]:
    """Tasks 1 and 2 (one token): judgment probabilities vs the Position of the token.

    p[agent]: (2 tasks, levels, positions, 3); task index 0 = task 1 (token L, correct = left),
    1 = task 2 (token R, correct = right). Top row: noise 0 (or the smallest level) as stacked
    bars; bottom row: P(correct) for every noisy level overlaid, coloured by level.
    """
    lv = _levels(levels)
    agents = _agents(p)
    i0 = int(np.argmin(lv))
    noisy = [k for k in range(len(lv)) if lv[k] > 0]
    norm, cmap = _level_norm(lv)
    task_info = ((0, "task 1 (token L)", LEFT), (1, "task 2 (token R)", RIGHT))
    n_ag = len(agents)
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(3.1 * 2 * n_ag + 0.35 * (n_ag - 1) + 0.9, 5.6),
                         layout="constrained")
        ratios = []
        for a in range(n_ag):
            ratios += [1, 1] + ([0.12] if a < n_ag - 1 else [])
        gs = fig.add_gridspec(2, len(ratios), width_ratios=ratios)
        bottom_axes = []
        ref = None
        for a, (label, arr) in enumerate(agents):
            arr = _probs(arr, (), f"fig6 {label}")
            if arr.ndim != 4 or arr.shape[0] != 2 or arr.shape[1] != len(lv):
                raise ValueError(f"fig6 {label}: expected (2, {len(lv)}, positions, 3), got {arr.shape}")
            npos = arr.shape[2]
            pos = np.arange(1, npos + 1)
            for t, tname, correct in task_info:
                ax = fig.add_subplot(gs[0, 3 * a + t], sharex=ref, sharey=ref)
                ref = ref or ax
                _stacked_bars(ax, pos, arr[t, i0])
                ax.set_title(f"{tname}\n(i) ε = {_fmt_level(lv[i0])}")
                ax.set_ylim(0, 1)
                ax.tick_params(labelbottom=False)
                ax2 = fig.add_subplot(gs[1, 3 * a + t], sharex=ref)
                ax2.plot(pos, arr[t, i0, :, correct], color="black", lw=0.9, ls="--", alpha=0.6,
                         drawstyle="steps-mid")
                for k in noisy:
                    ax2.plot(pos, arr[t, k, :, correct], color=cmap(norm(lv[k])), lw=1.1,
                             marker="o", ms=2.2, alpha=0.9)
                if not noisy:
                    ax2.text(0.5, 0.5, "no noisy levels", ha="center", va="center",
                             transform=ax2.transAxes, color="#777777")
                ax2.set_title(f"(ii) with noise: P({JUDGMENT_NAMES[correct]}) = P(correct)")
                ax2.set_ylim(-0.02, 1.02)
                _position_axis(ax2, npos)
                if t == 0:
                    ax.set_ylabel("judgment probability")
                    ax2.set_ylabel("P(correct judgment)")
                    ax.annotate(_agent_heading(a, label), xy=(0, 1), xycoords="axes fraction",
                                xytext=(0, 30), textcoords="offset points", ha="left",
                                va="bottom", fontweight="bold", fontsize=10)
                else:
                    ax.tick_params(labelleft=False)
                    ax2.tick_params(labelleft=False)
                bottom_axes.append(ax2)
        # legends: judgment colours (top) and noise level colourbar (bottom)
        handles = [Patch(color=JUDGMENT_COLORS[j], label=f"P({JUDGMENT_NAMES[j]})")
                   for j in (LEFT, RIGHT, NONE)]
        handles.append(Line2D([], [], color="black", ls="--", alpha=0.6,
                              label=f"P(correct), ε = {_fmt_level(lv[i0])}"))
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
        if noisy:
            sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
            cb = fig.colorbar(sm, ax=bottom_axes, shrink=0.9, aspect=15, pad=0.01)
            cb.set_label("noise level ε")
            cb.set_ticks(lv[noisy])
        _suptitle(fig, "Fig. 6  Tasks 1 and 2: judgment probabilities vs the Position of the token\n"
                     "(Position 1 is nearest the crotch; the agent meets larger Positions first)")
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 7

_T3_CMAPS = {LEFT: "Blues", RIGHT: "Reds", NONE: "Greys"}


def fig7_task3(p: Mapping[str, np.ndarray], levels, out_dir: Path, stem: str = "fig7_task3",
               noisy_level_index: int = -1) -> list[Path]:
    """Task 3 (both tokens): P(left), P(right), P(none) as heatmaps over (Position of token L,
    Position of token R), one row without noise and one at `levels[noisy_level_index]`.

    p[agent]: (levels, positions_L, positions_R, 3); index [iL, iR] is Positions (iL+1, iR+1).
    Every map shares the colour scale 0..1 (blue / red / grey shades per judgment).
    """
    lv = _levels(levels)
    agents = _agents(p)
    i0 = int(np.argmin(lv))
    i1 = int(np.arange(len(lv))[noisy_level_index])
    rows = [i0] if i1 == i0 else [i0, i1]
    n_ag = len(agents)
    norm = mcolors.Normalize(0, 1)
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(2.3 * 3 * n_ag + 0.3 * (n_ag - 1) + 0.4,
                                  2.4 * len(rows) + 1.3), layout="constrained")
        ratios = []
        for a in range(n_ag):
            ratios += [1, 1, 1] + ([0.1] if a < n_ag - 1 else [])
        gs = fig.add_gridspec(len(rows) + 1, len(ratios), width_ratios=ratios,
                              height_ratios=[1] * len(rows) + [0.06])
        ref = None
        for a, (label, arr) in enumerate(agents):
            arr = _probs(arr, (), f"fig7 {label}")
            if arr.ndim != 4 or arr.shape[0] != len(lv):
                raise ValueError(f"fig7 {label}: expected ({len(lv)}, 30, 30, 3), got {arr.shape}")
            nL, nR = arr.shape[1], arr.shape[2]
            ticks = [1] + list(range(5, max(nL, nR) + 1, 5))
            for c, j in enumerate((LEFT, RIGHT, NONE)):
                cmap = plt.get_cmap(_T3_CMAPS[j]).with_extremes(bad="#f2e6c9")
                for r, k in enumerate(rows):
                    ax = fig.add_subplot(gs[r, 4 * a + c], sharex=ref, sharey=ref)
                    ref = ref or ax
                    img = np.ma.masked_invalid(arr[k, :, :, j].T)  # image rows = Position R
                    ax.imshow(img, origin="lower", cmap=cmap, norm=norm,
                              extent=(0.5, nL + 0.5, 0.5, nR + 0.5), interpolation="nearest",
                              aspect="equal")
                    m = min(nL, nR) + 0.5
                    ax.plot([0.5, m], [0.5, m], color="black", lw=0.5, ls=":", alpha=0.6)
                    ax.set_xticks([t for t in ticks if t <= nL])
                    ax.set_yticks([t for t in ticks if t <= nR])
                    for sp in ax.spines.values():
                        sp.set_visible(True)
                        sp.set_linewidth(0.5)
                    tag = "(i)" if r == 0 else "(ii)"
                    ax.set_title(f"{tag} P({JUDGMENT_NAMES[j]}), ε = {_fmt_level(lv[k])}",
                                 fontsize=8.5)
                    if r == len(rows) - 1:
                        ax.set_xlabel("Position of token L")
                    else:
                        ax.tick_params(labelbottom=False)
                    if c == 0:
                        ax.set_ylabel("Position of token R")
                    else:
                        ax.tick_params(labelleft=False)
                    if r == 0 and c == 0:
                        ax.annotate(_agent_heading(a, label), xy=(0, 1),
                                    xycoords="axes fraction", xytext=(0, 16),
                                    textcoords="offset points", ha="left", va="bottom",
                                    fontweight="bold", fontsize=10)
                cax = fig.add_subplot(gs[len(rows), 4 * a + c])
                cb = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=_T3_CMAPS[j]), cax=cax,
                                  orientation="horizontal")
                cb.set_label(f"P({JUDGMENT_NAMES[j]})", labelpad=1)
                cb.set_ticks([0, 0.5, 1])
        _suptitle(fig, "Fig. 7  Task 3: judgment probabilities over the Positions of tokens L and R\n"
                     "(dotted diagonal: equal Positions)")
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 9

def choice_curve(p_task3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Choice response curve of task 3.

    p_task3: (levels, N, N, 3) with index [level, iL, iR, judgment] (Positions iL+1, iR+1).
    Returns d = Position(R) - Position(L) = -(N-1)..N-1 and p_right (levels, 2N-1): the mean of
    P(right) over every (L, R) pair with that d (each pair counts once, so d has N - |d| pairs);
    NaN entries are skipped, and a d with no finite entry gives NaN.
    """
    a = np.asarray(p_task3, dtype=float)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] != 3 or a.shape[1] != a.shape[2]:
        raise ValueError(f"choice_curve: expected (levels, N, N, 3), got {a.shape}")
    n = a.shape[1]
    pr = a[..., RIGHT]                               # (levels, iL, iR)
    il, ir = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    dd = (ir - il).ravel() + (n - 1)                 # bin 0 .. 2N-2
    flat = pr.reshape(pr.shape[0], -1)
    ok = np.isfinite(flat)
    nbin = 2 * n - 1
    sums = np.zeros((flat.shape[0], nbin))
    cnts = np.zeros((flat.shape[0], nbin))
    for k in range(flat.shape[0]):
        sums[k] = np.bincount(dd, weights=np.where(ok[k], flat[k], 0.0), minlength=nbin)
        cnts[k] = np.bincount(dd, weights=ok[k].astype(float), minlength=nbin)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnts > 0, sums / np.maximum(cnts, 1), np.nan)
    return np.arange(-(n - 1), n), mean


def _choice_axes(ax, d: np.ndarray) -> None:
    ax.axvline(0, color="black", lw=0.8)
    ax.axhline(0.5, color="#aaaaaa", lw=0.6, ls=":")
    ax.set_xlim(d.min() - 0.5, d.max() + 0.5)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xticks(np.arange(-(d.max() // 5) * 5, d.max() + 1, 5))
    # Agent starts at the bottom: the token with the larger Position is met first.
    ax.text(0.02, 0.97, "← token L met first\n(Position L > Position R)", transform=ax.transAxes,
            ha="left", va="top", fontsize=7.5, color=COLORS["left"])
    ax.text(0.98, 0.97, "token R met first →\n(Position R > Position L)", transform=ax.transAxes,
            ha="right", va="top", fontsize=7.5, color=COLORS["right"])
    ax.set_ylabel("P(right)")


def fig9_choice(p: Mapping[str, np.ndarray], levels, out_dir: Path,
                stem: str = "fig9_choice") -> list[Path]:
    """Choice response curves in task 3: P(right) vs d = Position(R) - Position(L), top row
    without noise, bottom row every noisy level overlaid. d > 0: token R is met first."""
    lv = _levels(levels)
    agents = _agents(p)
    i0 = int(np.argmin(lv))
    noisy = [k for k in range(len(lv)) if lv[k] > 0]
    norm, cmap = _level_norm(lv)
    n_ag = len(agents)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(2, n_ag, figsize=(4.6 * n_ag + 0.8, 5.6), sharey=True,
                                 squeeze=False, layout="constrained")
        for a, (label, arr) in enumerate(agents):
            d, pr = choice_curve(_probs(arr, (), f"fig9 {label}"))
            if pr.shape[0] != len(lv):
                raise ValueError(f"fig9 {label}: {pr.shape[0]} levels in data, {len(lv)} given")
            ax = axes[0, a]
            _choice_axes(ax, d)
            ax.plot(d, pr[i0], color="black", lw=1.3, marker="o", ms=2.8)
            ax.set_title(f"{_agent_heading(a, label)}  (i) ε = {_fmt_level(lv[i0])}",
                         loc="left")
            ax2 = axes[1, a]
            _choice_axes(ax2, d)
            ax2.plot(d, pr[i0], color="black", lw=0.9, ls="--", alpha=0.55)
            for k in noisy:
                ax2.plot(d, pr[k], color=cmap(norm(lv[k])), lw=1.1, marker="o", ms=2.0)
            if not noisy:
                ax2.text(0.5, 0.5, "no noisy levels", ha="center", va="center",
                         transform=ax2.transAxes, color="#777777")
            ax2.set_title(f"{_agent_heading(a, label)}  (ii) with noise", loc="left")
            ax2.set_xlabel("d = Position(R) − Position(L)")
            if a > 0:
                ax.set_ylabel("")
                ax2.set_ylabel("")
        if noisy:
            sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
            cb = fig.colorbar(sm, ax=axes[1, :].tolist(), aspect=15, pad=0.01)
            cb.set_label("noise level ε")
            cb.set_ticks(lv[noisy])
        fig.legend(handles=[Line2D([], [], color="black", ls="--", alpha=0.55,
                                   label=f"ε = {_fmt_level(lv[i0])} (reference)")],
                   loc="outside lower center", frameon=False)
        _suptitle(fig, "Fig. 9  Choice response curves in task 3 (mean over all pairs with the "
                     "same d)")
        return save_figure(fig, out_dir, stem)


# ----------------------------------------------------------------------------- Fig. 8

def fig8_basins(basins: Sequence[Mapping], out_dir: Path, stem: str = "fig8_basins",
                ncols: int | None = None) -> list[Path]:
    """Basins of judgment: for each entry, the judgment (0 none, 1 left, 2 right) when recurrent
    inputs i and j start at 0.5 + e1 and 0.5 + e2 (the other ten at 0.5).

    basin: {"title": str, "e1": (n1,), "e2": (n2,), "judgment": int (n2, n1) rows = e2,
    "inputs": (i, j)}.
    """
    basins = list(basins)
    if not basins:
        raise ValueError("fig8_basins: no basins")
    n = len(basins)
    ncols = ncols or min(n, 4)
    nrows = int(np.ceil(n / ncols))
    cmap = mcolors.ListedColormap(list(JUDGMENT_COLORS))
    norm = mcolors.BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(nrows, ncols, figsize=(2.7 * ncols + 0.3, 2.75 * nrows + 0.7),
                                 squeeze=False, layout="constrained")
        for k, b in enumerate(basins):
            ax = axes.flat[k]
            e1 = np.asarray(b["e1"], dtype=float)
            e2 = np.asarray(b["e2"], dtype=float)
            jd = np.asarray(b["judgment"])
            if jd.shape != (len(e2), len(e1)):
                raise ValueError(f"basin {k}: judgment {jd.shape} != (len(e2), len(e1)) = "
                                 f"{(len(e2), len(e1))}")
            h1 = (e1[1] - e1[0]) / 2 if len(e1) > 1 else 0.5
            h2 = (e2[1] - e2[0]) / 2 if len(e2) > 1 else 0.5
            ax.imshow(jd, origin="lower", cmap=cmap, norm=norm, interpolation="nearest",
                      extent=(e1[0] - h1, e1[-1] + h1, e2[0] - h2, e2[-1] + h2), aspect="auto")
            ax.plot(0, 0, marker="+", color="white", ms=8, mew=1.6)
            ax.plot(0, 0, marker="+", color="black", ms=6, mew=0.8)
            i, j = b.get("inputs", ("i", "j"))
            ax.set_xlabel(f"ε added to input {i}")
            ax.set_ylabel(f"ε added to input {j}")
            ax.set_xlim(-0.5, 0.5)
            ax.set_ylim(-0.5, 0.5)
            ax.set_xticks([-0.5, -0.25, 0, 0.25, 0.5])
            ax.set_yticks([-0.5, -0.25, 0, 0.25, 0.5])
            ax.set_aspect("equal")
            for s in ax.spines.values():
                s.set_visible(True)
                s.set_linewidth(0.5)
            ax.set_title(str(b.get("title", "")), fontsize=8.5)
        for ax in list(axes.flat)[n:]:
            ax.axis("off")
        handles = [Patch(color=JUDGMENT_COLORS[j], label=f"{JUDGMENT_NAMES[j]}")
                   for j in (LEFT, RIGHT, NONE)]
        handles.append(Line2D([], [], marker="+", color="black", ls="", ms=7,
                              label="ε = 0 (original run)"))
        fig.legend(handles=handles, loc="outside lower center", ncol=4 if ncols > 1 else 2,
                   frameon=False, title="judgment")
        _suptitle(fig, "Fig. 8  Basins of judgment (two recurrent inputs start at 0.5 + ε, "
                     "the others at 0.5)")
        return save_figure(fig, out_dir, stem)
