"""Fig. 4: trajectories in the T-maze and the motor outputs along them."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors as mcolors
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from .base import COLORS, JUDGMENT_NAMES, STYLE, agent_heading, agents_of, save_figure, suptitle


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
    agents = agents_of(traces)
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
                said = {"left": "ends left", "right": "ends right"}.get(jname, f"judgment: {jname}")
                ax_o.text(1.0, 1.02, said + (f" | {', '.join(extra)}" if extra else ""),  # short: beside the title
                          transform=ax_o.transAxes, ha="right", va="bottom", fontsize=7.5,
                          color=jcol)
                if r == n_rows - 1:
                    ax_o.set_xlabel("time step")
                if r == 0:
                    ax_m.set_title(agent_heading(a, label), loc="left", fontsize=10,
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
        suptitle(fig, "Fig. 4  Trajectories in the T-maze and dynamics of the motor outputs")
        return save_figure(fig, out_dir, stem)
