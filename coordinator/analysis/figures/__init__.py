"""The paper's figures (Figs. 3-9 of Nakajima, "Dynamics Underneath Symbols") from analysis numbers,
one module per family: `history` (Fig. 3), `traces` (Fig. 4), `probabilities` (Figs. 5, 6),
`task3` (Figs. 7, 9), `basins` (Fig. 8); `base` holds what they share.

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

from .base import COLORS, DPI, JUDGMENT_COLORS, JUDGMENT_NAMES, STYLE, kept, save_figure
from .basins import fig8_basins
from .history import fig3_history
from .probabilities import fig5_default, fig6_single
from .task3 import choice_curve, fig7_task3, fig9_choice
from .traces import fig4_traces

__all__ = [
    "COLORS", "DPI", "JUDGMENT_COLORS", "JUDGMENT_NAMES", "STYLE", "choice_curve", "fig3_history", "fig4_traces",
    "fig5_default", "fig6_single", "fig7_task3", "fig8_basins", "fig9_choice", "kept", "save_figure",
]
