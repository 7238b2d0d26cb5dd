"""Figs. 5 and 6: judgment probabilities against the noise level, without a token and with one."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from common.model.constants import LEFT, NONE, RIGHT

from .base import (AGENT_STYLES, JUDGMENT_COLORS, JUDGMENT_NAMES, STYLE, agent_heading, agents_of, fmt_level,
                   level_scale, levels_of, probs_of, save_figure, suptitle)


def fig5_default(p: Mapping[str, np.ndarray], levels, out_dir: Path,
                 stem: str = "fig5_default") -> list[Path]:
    """Default condition (no tokens): P(right) (bold) and P(left), P(none) (faint) vs noise level."""
    lv = levels_of(levels)
    agents = agents_of(p)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 3.5), layout="constrained")
        for i, (label, arr) in enumerate(agents):
            a = probs_of(arr, (len(lv), 3), f"fig5 {label}")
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
        ax.set_xticklabels([fmt_level(e) for e in lv])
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
    lv, i0, noisy, norm, cmap = level_scale(levels)
    agents = agents_of(p)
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
            arr = probs_of(arr, (), f"fig6 {label}")
            if arr.ndim != 4 or arr.shape[0] != 2 or arr.shape[1] != len(lv):
                raise ValueError(f"fig6 {label}: expected (2, {len(lv)}, positions, 3), got {arr.shape}")
            npos = arr.shape[2]
            pos = np.arange(1, npos + 1)
            for t, tname, correct in task_info:
                ax = fig.add_subplot(gs[0, 3 * a + t], sharex=ref, sharey=ref)
                ref = ref or ax
                _stacked_bars(ax, pos, arr[t, i0])
                ax.set_title(f"{tname}\n(i) ε = {fmt_level(lv[i0])}")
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
                    ax.annotate(agent_heading(a, label), xy=(0, 1), xycoords="axes fraction",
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
                              label=f"P(correct), ε = {fmt_level(lv[i0])}"))
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
        if noisy:
            sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
            cb = fig.colorbar(sm, ax=bottom_axes, shrink=0.9, aspect=15, pad=0.01)
            cb.set_label("noise level ε")
            cb.set_ticks(lv[noisy])
        suptitle(fig, "Fig. 6  Tasks 1 and 2: judgment probabilities vs the Position of the token\n"
                     "(Position 1 is nearest the crotch; the agent meets larger Positions first)")
        return save_figure(fig, out_dir, stem)
