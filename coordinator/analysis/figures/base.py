"""What every figure shares: the palette and style, saving (`save_figure`, `kept`) and the
checks and labels of the figures' inputs."""
from __future__ import annotations

import string
import textwrap
from contextlib import contextmanager
from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import colors as mcolors  # noqa: E402

from common.model.constants import JUDGMENTS as JUDGMENT_NAMES  # noqa: E402,F401  (the figures take it from here)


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


def agent_heading(i: int, label: str) -> str:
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


def agents_of(data: Mapping) -> list[tuple[str, object]]:
    items = list(data.items())
    if not items:
        raise ValueError("need at least one agent")
    return [(str(k), v) for k, v in items]


def levels_of(levels) -> np.ndarray:
    lv = np.asarray(levels, dtype=float).reshape(-1)
    if lv.size == 0:
        raise ValueError("need at least one noise level")
    return lv


def probs_of(p, shape_tail: tuple, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.shape[-1] != 3:
        raise ValueError(f"{what}: last axis must be (P(none), P(left), P(right)), got {a.shape}")
    if shape_tail and a.shape[-len(shape_tail):] != shape_tail:
        raise ValueError(f"{what}: expected shape (..., {shape_tail}), got {a.shape}")
    return a


def level_norm(levels: np.ndarray):
    noisy = levels[levels > 0]
    lo = float(noisy.min()) if noisy.size else 0.0
    hi = float(noisy.max()) if noisy.size else 1.0
    if hi <= lo:
        lo, hi = lo - 0.05, hi + 0.05
    return mcolors.Normalize(vmin=lo, vmax=hi), plt.get_cmap(LEVEL_CMAP)


def level_scale(levels):
    """The levels as an array, the index of the smallest (the row without noise), the indices of
    the noisy levels, and the colour norm and map of the noisy levels."""
    lv = levels_of(levels)
    noisy = [k for k in range(len(lv)) if lv[k] > 0]
    return lv, int(np.argmin(lv)), noisy, *level_norm(lv)


def fmt_level(e: float) -> str:
    return f"{e:g}"


def suptitle(fig, text: str, fontsize: float = 10.5) -> None:
    """Figure title wrapped to the figure's width."""
    width_pt = fig.get_figwidth() * 72
    per_line = max(20, int(width_pt / (0.56 * fontsize)))
    lines = []
    for part in text.split("\n"):
        lines += textwrap.wrap(part, per_line) or [""]
    fig.suptitle("\n".join(lines), fontsize=fontsize)
