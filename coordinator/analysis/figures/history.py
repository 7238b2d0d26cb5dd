"""Fig. 3: the best individual's scores over the generations."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np

from .base import COLORS, STYLE, save_figure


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
        # task 3 wide and pale underneath: where a task line runs at the same score (1500 for
        # tasks 1 and 3 of a solver) both stay visible
        series = [
            ("best_task3", "task 3 (tokens L and R)", COLORS["task3"], "-", 3.2, 0.45),
            ("best_task1", "task 1 (token L)", COLORS["left"], "-", 1.3, 1.0),
            ("best_task2", "task 2 (token R)", COLORS["right"], (0, (5, 2)), 1.3, 1.0),
            ("best_total", "total", COLORS["total"], "-", 2.0, 1.0),
            ("mean_total", "population mean of total", COLORS["total"], "--", 1.0, 0.85),
            ("median_total", "population median of total", COLORS["none"], ":", 1.2, 0.85),
        ]
        for key, label, color, ls, lw, alpha in series:
            if key in history and history[key] is not None:
                y = np.asarray(history[key], dtype=float)
                ax.plot(gen, y, color=color, ls=ls, lw=lw, label=label, alpha=alpha)
        if agents:
            for i, (label, g) in enumerate(agents.items()):
                ax.axvline(g, color="#555555", lw=0.9, ls=(0, (4, 3)), zorder=0)
                named = label if "gen" in label else f"{label}\n(gen. {g})"  # "Agent 1 (gen 100)" names it already
                right = gen.size and g > (gen.min() + gen.max()) / 2  # the label inside the axes, on the line's inner side
                ax.annotate(named, xy=(g, 1.0), xycoords=("data", "axes fraction"),
                            xytext=(-3 if right else 3, -3), textcoords="offset points",
                            ha="right" if right else "left", va="top", fontsize=8, color="#333333")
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
        fig.legend(loc="outside lower center", frameon=False, ncol=3)  # beside the data, never over it
        return save_figure(fig, out_dir, stem)
