"""Figs. 7 and 9: task 3 (both tokens), its judgment maps and its choice response curves."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors as mcolors
from matplotlib.lines import Line2D

from common.model.constants import LEFT, NONE, RIGHT

from .base import (COLORS, JUDGMENT_NAMES, STYLE, agent_heading, agents_of, fmt_level, level_scale, levels_of,
                   probs_of, save_figure, suptitle)


_T3_CMAPS = {LEFT: "Blues", RIGHT: "Reds", NONE: "Greys"}


def fig7_task3(p: Mapping[str, np.ndarray], levels, out_dir: Path, stem: str = "fig7_task3",
               noisy_level_index: int = -1) -> list[Path]:
    """Task 3 (both tokens): P(left), P(right), P(none) as heatmaps over (Position of token L,
    Position of token R), one row without noise and one at `levels[noisy_level_index]`.

    p[agent]: (levels, positions_L, positions_R, 3); index [iL, iR] is Positions (iL+1, iR+1).
    Every map shares the colour scale 0..1 (blue / red / grey shades per judgment).
    """
    lv = levels_of(levels)
    agents = agents_of(p)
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
            arr = probs_of(arr, (), f"fig7 {label}")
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
                    ax.set_title(f"{tag} P({JUDGMENT_NAMES[j]}), ε = {fmt_level(lv[k])}",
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
                        ax.annotate(agent_heading(a, label), xy=(0, 1),
                                    xycoords="axes fraction", xytext=(0, 16),
                                    textcoords="offset points", ha="left", va="bottom",
                                    fontweight="bold", fontsize=10)
                cax = fig.add_subplot(gs[len(rows), 4 * a + c])
                cb = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=_T3_CMAPS[j]), cax=cax,
                                  orientation="horizontal")
                cb.set_label(f"P({JUDGMENT_NAMES[j]})", labelpad=1)
                cb.set_ticks([0, 0.5, 1])
        suptitle(fig, "Fig. 7  Task 3: judgment probabilities over the Positions of tokens L and R\n"
                     "(dotted diagonal: equal Positions)")
        return save_figure(fig, out_dir, stem)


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
    lv, i0, noisy, norm, cmap = level_scale(levels)
    agents = agents_of(p)
    n_ag = len(agents)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(2, n_ag, figsize=(4.6 * n_ag + 0.8, 5.6), sharey=True,
                                 squeeze=False, layout="constrained")
        for a, (label, arr) in enumerate(agents):
            d, pr = choice_curve(probs_of(arr, (), f"fig9 {label}"))
            if pr.shape[0] != len(lv):
                raise ValueError(f"fig9 {label}: {pr.shape[0]} levels in data, {len(lv)} given")
            ax = axes[0, a]
            _choice_axes(ax, d)
            ax.plot(d, pr[i0], color="black", lw=1.3, marker="o", ms=2.8)
            ax.set_title(f"{agent_heading(a, label)}  (i) ε = {fmt_level(lv[i0])}",
                         loc="left")
            ax2 = axes[1, a]
            _choice_axes(ax2, d)
            ax2.plot(d, pr[i0], color="black", lw=0.9, ls="--", alpha=0.55)
            for k in noisy:
                ax2.plot(d, pr[k], color=cmap(norm(lv[k])), lw=1.1, marker="o", ms=2.0)
            if not noisy:
                ax2.text(0.5, 0.5, "no noisy levels", ha="center", va="center",
                         transform=ax2.transAxes, color="#777777")
            ax2.set_title(f"{agent_heading(a, label)}  (ii) with noise", loc="left")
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
                                   label=f"ε = {fmt_level(lv[i0])} (reference)")],
                   loc="outside lower center", frameon=False)
        suptitle(fig, "Fig. 9  Choice response curves in task 3 (mean over all pairs with the "
                     "same d)")
        return save_figure(fig, out_dir, stem)
