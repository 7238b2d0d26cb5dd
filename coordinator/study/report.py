"""A study's tables and page: metrics.csv, run_claims.csv, claims.csv and study.html.

Everything is computed from the run directories (history.csv, fingerprints.npz), so the tables
of a resumed study equal those of one never interrupted.
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from ..analysis import figures as F
from ..analysis.report import write_report
from ..ga.rundir import read_history
from common.model.mazecheck import check_maze
from common.ops import write_csv

from .claims import AGENT1_CLAIMS, CLAIMS, claims_of, decide, verdict, wilson
from .fingerprint import CLASS_RULES, CLASSES, load_fingerprints
from .spec import StudySpec, second_agent1

METRICS = ("cell", "seed", "generation", "agent", "best_total", "strategy", "single_accuracy",
           "first_token_fraction", "task3_p_left", "default_judgment", "default_preference_fall")
PAPER_AGENT1_TOTAL = 2900  # about the paper's Agent 1: 20 of 60 single-token trials correct (issue 17)
SCREENING = ("cell", "maze", "checks_hold", "runs", "gen1_median", "gen1_min", "gen1_max", "gen100_median",
             "gen100_min", "gen100_max", "reached_max", "first_max_median", "reproduced", "reproduced_second",
             "reached_95", "first_95_median")
PACE = ("cell", "seed", "first_95", "best_gen100")  # pace.csv: per run (issue 38)
NEAR_MAX = 0.95  # "solved": the best total at least this share of the maximum


def collect(study: StudySpec, out: Path) -> list[dict]:
    """Every finished run: its cell, seed, history and fingerprints."""
    runs = []
    for cell, seed in study.runs():
        spec = cell.run_spec(seed)
        path = out / "runs" / spec.run_name
        saved = load_fingerprints(path)
        if saved is None or saved["spec_hash"] != spec.hash():
            continue
        runs.append({"cell": cell.name, "seed": seed, "spec": spec, "history": read_history(path / "history.csv"),
                     **saved})
    return runs


def _max_total(spec) -> int:
    return spec.model.max_total(spec.ga.trials)


def claim_columns(study: StudySpec) -> list[tuple[str, str]]:
    """(claim id, Agent-1 rule) of every judged claim: all claims under the study's Agent-1 rule,
    then the Agent-1 claims under the second rule (`second_agent1`)."""
    one, two = str(study.agent1), str(second_agent1(study.agent1))
    return [(c.id, one if c.id in AGENT1_CLAIMS else "-") for c in CLAIMS] + [(c, two) for c in AGENT1_CLAIMS]


def judge(r: dict, max_total: int) -> dict[tuple[str, str], bool]:
    """Every claim of one run, keyed like `claim_columns`."""
    best = dict(zip(r["history"]["generation"].astype(int), r["history"]["best_total"].astype(int)))
    args = (best, max_total, r["fingerprints"], r["basins"], r["dynamics"])
    one = decide(*args, r["agent1"], r["agent2"], r["rules"])
    two = decide(*args, r["agent1_alt"], r["agent2"], r["rules"])
    return {**{(c, r["rule1"] if c in AGENT1_CLAIMS else "-"): v for c, v in one.items()},
            **{(c, r["rule2"]): two[c] for c in AGENT1_CLAIMS}}


def write_study(study: StudySpec, out: Path) -> Path:
    out = Path(out)
    runs = collect(study, out)
    cols = claim_columns(study)
    rule1, rule2 = str(study.agent1), str(second_agent1(study.agent1))
    metrics, per_run = [], []
    for r in runs:
        r["rule1"], r["rule2"], r["rules"] = rule1, rule2, study.rules
        best = dict(zip(r["history"]["generation"].astype(int), r["history"]["best_total"].astype(int)))
        for g, fp in sorted(r["fingerprints"].items()):
            agent = "+".join(a for a, ag in (("agent1", r["agent1"]), ("agent1_alt", r["agent1_alt"]),
                                              ("agent2", r["agent2"])) if ag == g)
            metrics.append([r["cell"], r["seed"], g, agent, best[g], fp.strategy(), f"{fp.single_accuracy():.4f}",
                            f"{fp.first_token_fraction():.4f}", f"{fp.task3_p(1):.4f}", fp.default,
                            f"{fp.preferred_fall():.2f}"])
        r["claims"] = judge(r, _max_total(r["spec"]))
        per_run.append([r["cell"], r["seed"], r["agent1"], r["agent1_alt"], r["agent2"],
                        *[int(r["claims"][c]) for c in cols]])
    write_csv(out / "metrics.csv", METRICS, metrics)
    write_csv(out / "run_claims.csv", ["cell", "seed", "agent1", "agent1_alt", "agent2",
                                       *[c if a in ("-", rule1) else f"{c}@{a}" for c, a in cols]], per_run)
    table = []
    for cell in study.cells:
        rs = [r for r in runs if r["cell"] == cell.name]
        for c, a in cols:
            k, n = sum(r["claims"][(c, a)] for r in rs), len(rs)
            lo, hi = wilson(k, n)
            table.append([cell.name, c, a, k, n, f"{k / n:.3f}" if n else "", f"{lo:.3f}", f"{hi:.3f}", verdict(k, n)])
    write_csv(out / "claims.csv", ["cell", "claim", "agent1_rule", "holds", "runs", "fraction", "wilson_lo",
                                   "wilson_hi", "verdict"], table)
    screening = screening_rows(study, runs, table)
    write_csv(out / "screening.csv", SCREENING, screening)
    write_csv(out / "pace.csv", PACE, [[r["cell"], r["seed"], first_near_max(r) or "never", best_at(r, 100)]
                                       for r in runs])
    among = None if study.choice == "most-claims" else agent1_back(table, str(study.agent1))
    chosen = choose_cell(screening, among)
    why = "no cell passes every maze check with finished runs" if among is None else \
        f"no cell brings the paper's Agent 1 back (C3 and C12 reproduced for {study.agent1})"
    (out / "choice.txt").write_text((chosen or f"none: {why}") + "\n")
    figs = []
    if runs:
        figs.append(("Claims x cells: the fraction of runs in which each claim holds (colour), k/n and the verdict "
                     "(R reproduced, N not reproduced, ? undecided); the Agent-1 rule in brackets.",
                     _matrix(study, table, out)))
        figs.append(("Claims across seeds: the fraction of runs in which each claim holds, with its Wilson 95 % "
                     "interval (one colour per cell).", _forest(study, table, out)))
        figs.append(("Strategy class of the best genome of every measured generation, one row per seed, "
                     "one panel per cell.", _classes(study, runs, out)))
        figs.append(("Left: the first generation whose best total is the maximum. Right: the first generation "
                     "from which the run's final strategy class holds to the end.", _firsts(study, runs, out)))
        figs.append((f"The pace of evolution, one point per run: left, the first generation whose best total is at "
                     f"least {NEAR_MAX * 100:.0f} % of the maximum (log scale; never: at the right edge); right, the best "
                     f"total at generation 100 (the paper's Agent 1: about {PAPER_AGENT1_TOTAL}).",
                     _pace(study, runs, out)))
    text = {c.id: c.text for c in CLAIMS}
    numbers = [(f"{row[0]}: {row[1]} {text[row[1]]}" + ("" if row[2] == "-" else f" (Agent 1: {row[2]})"),
                f"{row[3]} of {row[4]} runs ({row[5] or '-'}; 95 % CI {row[6]}..{row[7]}): {row[8]}") for row in table]
    numbers += [("verdict words (stated before the numbers)", "reproduced: the interval's lower end is above 0.5; "
                 "not reproduced: its upper end is below 0.5; undecided otherwise")]
    numbers += [(f"rule {c.id}", c.rule) for c in claims_of(study.rules)]
    numbers += [("strategy classes", "always-left / always-right / no-judgment: one judgment for all single-token "
                 f"conditions; partial: single-token accuracy below {CLASS_RULES['discriminates']}; discriminating: "
                 f"follows-first-token (at least {CLASS_RULES['follows-first-token']} of unequal task-3 pairs judged by "
                 f"the token met first), any-L-left (task-3 P(left) at least {CLASS_RULES['any-L-left']}), other")]
    for cell in study.cells:
        rs = [r for r in runs if r["cell"] == cell.name]
        if rs:
            numbers.append((f"{cell.name}: first generation at {NEAR_MAX * 100:.0f} % of the maximum, by seed",
                            ", ".join(f"{r['seed']}: {first_near_max(r) or 'never'}" for r in rs)))
            numbers.append((f"{cell.name}: best total at generation 100, by seed",
                            ", ".join(f"{r['seed']}: {best_at(r, 100)}" for r in rs)))
    numbers += [("rule set", f"{study.rules} (coordinator/study/claims.py: RULE_SETS)")]
    numbers += [("agents", f"Agent 1: {rule1} (and, for the Agent-1 claims, {rule2}); Agent 2: {study.agent2}"),
                ("runs finished", f"{len(runs)} of {len(study.runs())}"),
                ("the choice rule's cell (docs/REPLICATION.md)", chosen or "none")]
    return write_report(out, figs, numbers, title=f"Study {study.name}", notes=(
        f"{len(runs)} finished runs in {len(study.cells)} cells ({', '.join(c.name for c in study.cells)}). "
        "Every number comes from the run directories under runs/ (metrics.csv, run_claims.csv, claims.csv, "
        "screening.csv, pace.csv)."), figures_first=True
    ).rename(out / "study.html")


def screening_rows(study: StudySpec, runs: list[dict], table: list) -> list[list]:
    """One row per cell: its maze and checks, best totals at generations 1 and 100, the first
    generation at the maximum, and the claims reproduced under each Agent-1 rule."""
    rows = []
    rule1 = str(study.agent1)
    for cell in study.cells:
        rs = [r for r in runs if r["cell"] == cell.name]
        checks = check_maze(cell.spec.maze.load())
        g1 = [int(r["history"]["best_total"][0]) for r in rs]
        g100 = [int(dict(zip(r["history"]["generation"].astype(int), r["history"]["best_total"].astype(int)))
                    .get(100, r["history"]["best_total"][-1])) for r in rs]
        firsts = [g for g in (first_maximum(r) for r in rs) if g is not None]
        near = [first_near_max(r) for r in rs]
        mine = [t for t in table if t[0] == cell.name]
        one = sum(t[8] == "reproduced" for t in mine if t[2] in ("-", rule1))
        two = sum(t[8] == "reproduced" for t in mine if t[2] not in ("-", rule1)) + \
            sum(t[8] == "reproduced" for t in mine if t[2] == "-")
        med = (lambda v: f"{np.median(v):.0f}" if v else "")
        rows.append([cell.name, cell.spec.maze.name, int(all(c.holds for c in checks)), len(rs),
                     med(g1), min(g1, default=""), max(g1, default=""), med(g100), min(g100, default=""),
                     max(g100, default=""), len(firsts), med(firsts), one, two,
                     sum(g is not None for g in near), median_generation(near)])
    return rows


def first_near_max(r) -> int | None:
    """The first generation whose best total is at least NEAR_MAX of the maximum (None: never)."""
    best = r["history"]["best_total"]
    hit = np.flatnonzero(best >= NEAR_MAX * _max_total(r["spec"]))
    return int(r["history"]["generation"][hit[0]]) if hit.size else None


def best_at(r, generation: int) -> int:
    """The best total of `generation` (of the last, if the run is shorter)."""
    h = r["history"]
    return int(dict(zip(h["generation"].astype(int), h["best_total"].astype(int))).get(generation, h["best_total"][-1]))


def median_generation(gens: list) -> str:
    """The median of first generations, a run that never got there counting as later than any
    ("never" when the median is one of those); "" for no runs."""
    if not gens:
        return ""
    v = sorted(np.inf if g is None else g for g in gens)
    m = float(np.median(v))
    return "never" if not np.isfinite(m) else f"{m:.0f}"


AGENT1_BACK = ("C3", "C12")  # reproduced for the paper's Agent 1: a half-trained Agent 1 brought back


def agent1_back(table: list, rule: str) -> set[str]:
    """The cells that bring a half-trained Agent 1 back (docs/REPLICATION.md): C3 and C12 both
    reproduced for the Agent 1 of `rule`."""
    cells = {row[0] for row in table}
    return {c for c in cells if all(any(r[0] == c and r[1] == cid and r[2] == rule and r[8] == "reproduced"
                                        for r in table) for cid in AGENT1_BACK)}


def choose_cell(screening: list[list], among: set[str] | None = None) -> str | None:
    """The rule fixed before the screening's numbers (docs/REPLICATION.md): among the cells whose
    maze passes every check (and, given `among`, that are among those), the most claims
    reproduced under the paper's Agent 1, then under the second Agent-1 rule, then the median
    generation-100 best total closest to 2,900, then the cell listed first."""
    ok = [(k, r) for k, r in enumerate(screening) if r[2] == 1 and r[3] > 0 and (among is None or r[0] in among)]
    if not ok:
        return None
    k, r = min(ok, key=lambda kr: (-kr[1][12], -kr[1][13], abs(float(kr[1][7]) - PAPER_AGENT1_TOTAL), kr[0]))
    return r[0]


def claim_label(cid: str, rule: str, width: int | None = None) -> str:
    """A claim's label: its id and text (cut at a word, with an ellipsis, to `width`
    characters), and the Agent-1 rule it is judged under."""
    text = next(c.text for c in CLAIMS if c.id == cid)
    if width is not None and len(text) > width:
        text = text[:width].rsplit(" ", 1)[0].rstrip(",;:") + "\u2026"
    return f"{cid} {text}" + ("" if rule == "-" else f" [{rule}]")


def _ink(rgba) -> str:
    """Black or white, whichever reads on a background of colour `rgba`."""
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _matrix(study, table, out: Path) -> Path:
    import matplotlib.pyplot as plt

    cells = [c.name for c in study.cells]
    cols = claim_columns(study)
    frac = np.full((len(cols), len(cells)), np.nan)
    cmap = plt.get_cmap("RdYlGn")
    with plt.rc_context(F.STYLE):
        fig, ax = plt.subplots(figsize=(3.6 + 0.75 * len(cells), 0.9 + 0.27 * len(cols)), layout="constrained")
        for i, (cid, rule) in enumerate(cols):
            for j, cell in enumerate(cells):
                row = next(r for r in table if r[0] == cell and r[1] == cid and r[2] == rule)
                if row[4]:
                    frac[i, j] = row[3] / row[4]
                    mark = {"reproduced": "R", "not reproduced": "N"}.get(row[8], "?")
                    ax.text(j, i, f"{row[3]}/{row[4]} {mark}", ha="center", va="center", fontsize=6.5,
                            color=_ink(cmap(frac[i, j])))
        ax.imshow(np.ma.masked_invalid(frac), cmap=cmap, vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(cells)))
        ax.set_xticklabels(cells, rotation=40, ha="right", fontsize=7)
        ax.set_yticks(range(len(cols)))
        ax.set_yticklabels([claim_label(cid, rule, 34) for cid, rule in cols], fontsize=6.5)
        F.save_figure(fig, out, "claims_matrix")
    return out / "claims_matrix.png"


def _forest(study, table, out: Path) -> Path:
    import matplotlib.pyplot as plt

    cells = [c.name for c in study.cells]
    with plt.rc_context(F.STYLE):
        rows = len(claim_columns(study)) * max(1, len(cells))
        fig, ax = plt.subplots(figsize=(7.2, min(0.32, 24 / rows) * rows + 1.2), layout="constrained")
        y = 0
        ticks, labels = [], []
        colors = plt.get_cmap("tab10")
        cols = claim_columns(study)
        for cid, rule in cols:
            for k, cell in enumerate(cells):
                row = next(r for r in table if r[0] == cell and r[1] == cid and r[2] == rule)
                if row[4]:
                    frac, lo, hi = float(row[5]), float(row[6]), float(row[7])
                    ax.errorbar(frac, y, xerr=[[frac - lo], [hi - frac]], fmt="o", color=colors(k % 10), ms=4,
                                capsize=2, label=cell if (cid, rule) == cols[0] else None)
                y -= 1
            ticks.append(y + (len(cells) + 1) / 2)
            labels.append(textwrap.fill(claim_label(cid, rule), 52, break_on_hyphens=False))
            y -= 0.6
        ax.axvline(0.5, color="#888888", lw=0.8, ls=":")
        ax.set_yticks(ticks)
        ax.set_yticklabels(labels, fontsize=7.5)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("fraction of runs (Wilson 95 % interval)")
        if len(cells) > 1:
            ax.legend(loc="lower right", frameon=False)
        F.save_figure(fig, out, "claims_forest")
    return out / "claims_forest.png"


def _classes(study, runs, out: Path) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib import colors as mcolors
    from matplotlib.patches import Patch

    palette = ["#1f5fbf", "#d62728", "#8c8c8c", "#e8c15a", "#2ca02c", "#9467bd", "#17becf"]
    cmap = mcolors.ListedColormap(palette)
    cells = [c for c in study.cells if any(r["cell"] == c.name for r in runs)]
    seeds = [sum(r["cell"] == c.name for r in runs) for c in cells]
    with plt.rc_context(F.STYLE):
        fig, axes = plt.subplots(len(cells), 1, figsize=(7.2, 1.2 + 0.5 * len(cells) + 0.2 * sum(seeds)),
                                 squeeze=False, layout="constrained", gridspec_kw={"height_ratios": seeds})
        for ax, cell in zip(axes[:, 0], cells):
            rs = [r for r in runs if r["cell"] == cell.name]
            gens = sorted({g for r in rs for g in r["fingerprints"]})
            img = np.full((len(rs), len(gens)), np.nan)
            for i, r in enumerate(rs):
                for j, g in enumerate(gens):
                    if g in r["fingerprints"]:
                        img[i, j] = CLASSES.index(r["fingerprints"][g].strategy())
            ax.imshow(np.ma.masked_invalid(img), aspect="auto", interpolation="nearest", cmap=cmap,
                      vmin=-0.5, vmax=len(CLASSES) - 0.5, extent=(gens[0], gens[-1], len(rs) - 0.5, -0.5))
            ax.set_yticks(range(len(rs)))
            ax.set_yticklabels([f"seed {r['seed']}" for r in rs], fontsize=7)
            ax.set_title(f"cell {cell.name}", loc="left")
        axes[-1, 0].set_xlabel("generation")
        fig.legend(handles=[Patch(color=palette[k], label=c) for k, c in enumerate(CLASSES)],
                   loc="outside lower center", ncol=4, frameon=False, fontsize=7.5)
        F.save_figure(fig, out, "strategy_classes")
    return out / "strategy_classes.png"


def first_maximum(r) -> int | None:
    best = r["history"]["best_total"]
    hit = np.flatnonzero(best >= _max_total(r["spec"]))
    return int(r["history"]["generation"][hit[0]]) if hit.size else None


def final_strategy_since(r) -> int:
    """The first measured generation from which the run's last strategy class holds to the end."""
    gens = sorted(r["fingerprints"])
    classes = [r["fingerprints"][g].strategy() for g in gens]
    k = len(classes) - 1
    while k > 0 and classes[k - 1] == classes[-1]:
        k -= 1
    return gens[k]


def _pace(study, runs, out: Path) -> Path:
    import matplotlib.pyplot as plt

    cells = [c for c in study.cells if any(r["cell"] == c.name for r in runs)]
    last = max(c.spec.ga.generations for c in study.cells)
    never = last * 1.6  # where "never" is drawn, past the last generation
    rng = np.random.default_rng(0)  # the points' vertical jitter: display only
    with plt.rc_context(F.STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(7.2, max(2.4, 1.3 + 0.3 * len(cells))), layout="constrained",
                                  sharey=True)
        for k, cell in enumerate(cells):
            rs = [r for r in runs if r["cell"] == cell.name]
            y = k + rng.uniform(-0.18, 0.18, len(rs))
            first = np.array([first_near_max(r) or never for r in rs], dtype=float)
            a.scatter(first, y, s=12, color=np.where(first >= never, "#8c8c8c", "#1f5fbf"))
            b.scatter([best_at(r, 100) for r in rs], y, s=12, color="#1f5fbf")
        a.set_xscale("log")
        a.axvline(last, color="#888888", lw=0.8, ls=":")
        a.set_xlim(0.8, never * 1.3)
        a.set_xlabel(f"first generation at {NEAR_MAX * 100:.0f} % of the maximum\n(never: right of the dotted line)")
        b.axvline(PAPER_AGENT1_TOTAL, color="#d62728", lw=0.8, ls=":")
        b.set_xlabel("best total at generation 100\n(dotted: the paper's Agent 1)")
        a.set_yticks(range(len(cells)))
        a.set_yticklabels([c.name for c in cells], fontsize=7)
        a.set_ylim(len(cells) - 0.5, -0.5)
        F.save_figure(fig, out, "pace")
    return out / "pace.png"


def _firsts(study, runs, out: Path) -> Path:
    import matplotlib.pyplot as plt

    with plt.rc_context(F.STYLE):
        fig, (a, b) = plt.subplots(1, 2, figsize=(7.2, 2.8), layout="constrained")
        for k, cell in enumerate(study.cells):
            rs = [r for r in runs if r["cell"] == cell.name]
            first = [g for g in (first_maximum(r) for r in rs) if g is not None]
            since = [final_strategy_since(r) for r in rs]
            a.plot(sorted(first), np.arange(1, len(first) + 1) / max(1, len(rs)), drawstyle="steps-post",
                   marker="o", ms=3, label=cell.name)
            b.plot(sorted(since), np.arange(1, len(since) + 1) / max(1, len(rs)), drawstyle="steps-post",
                   marker="o", ms=3, label=cell.name)
        last = max(c.spec.ga.generations for c in study.cells)
        for ax, t in ((a, "first generation at the maximum"), (b, "final strategy from generation")):
            ax.set_xlabel(t)
            ax.set_ylabel("fraction of runs")
            ax.set_ylim(0, 1.05)
            ax.set_xlim(0, last * 1.02)  # the study's generations, however few points
        a.legend(frameon=False)
        F.save_figure(fig, out, "first_generations")
    return out / "first_generations.png"
