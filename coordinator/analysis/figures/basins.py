"""Fig. 8: basins of judgment over the initial values of two recurrent inputs."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import colors as mcolors
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from common.model.constants import LEFT, NONE, RIGHT

from .base import JUDGMENT_COLORS, JUDGMENT_NAMES, STYLE, save_figure, suptitle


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
        suptitle(fig, "Fig. 8  Basins of judgment (two recurrent inputs start at 0.5 + ε, "
                     "the others at 0.5)")
        return save_figure(fig, out_dir, stem)
