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
