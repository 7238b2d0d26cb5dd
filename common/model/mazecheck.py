"""The paper's geometric statements about the maze, as checks of a `Maze` (docs/MODEL.md section 10).

`check_maze(maze)` returns six `Check`s, in this order:

1. token-rows      "The region stretches for 30 cell lines downward from the crotch"
2. tokens-centred  "Tokens are centered in the arm"
3. climb-59        Agent 2: forward "till timestep 59", then right to the right arm, no crash
4. left-49         Agent 1: left at timestep 49, a crash on the left wall at timestep 50
5. pairs-passable  task 3: both tokens placed, an arm end can still be reached
6. tokens-distinct "two types of tokens": L and R read differently in the 3 x 3 window

The moves and the sensors are those of docs/MODEL.md section 3: forward (-1, 0), left (0, -1),
right (0, 1), never down; token cells are occupied; a move into an occupied cell is a crash (the
agent stays); sensor bit k = 3*(dr+1) + (dc+1).  Pure numpy/python, no I/O.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .maze import Maze

STATED_POSITIONS = 30  # "30 cell lines", "from Position 1 to Position 30"
CLIMB_FORWARD = 59  # Agent 2: the forward output is the largest "till timestep 59"
LEFT_FORWARD = 49  # Agent 1: "in timestep 49 the left output exceeds ... the forward output"
DISTINCT_POSITION = 15  # a middle Position for tokens-distinct

FORWARD, LEFT, RIGHT = (-1, 0), (0, -1), (0, 1)


@dataclass(frozen=True)
class Check:
    """One statement of the paper checked on one maze."""

    id: str  # short slug, e.g. "climb-59"
    statement: str  # the paper's statement, quoted briefly
    holds: bool
    detail: str  # one line with the numbers

    def to_json(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------ geometry helpers

def _occupied(maze: Maze, cells=()) -> np.ndarray:
    """The grid with `cells` (token cells) set occupied."""
    occ = maze.grid.astype(np.uint8, copy=True)
    for r, c in cells:
        occ[r, c] = 1
    return occ


def _span(occ: np.ndarray, r: int, c: int) -> tuple[int, int]:
    """The maximal run (lo, hi) of empty cells in row r containing column c (an empty cell)."""
    lo = hi = c
    while lo - 1 >= 0 and not occ[r, lo - 1]:
        lo -= 1
    while hi + 1 < occ.shape[1] and not occ[r, hi + 1]:
        hi += 1
    return lo, hi


def _walk(maze: Maze, occ: np.ndarray, cell, move, limit: int | None = None):
    """Repeat `move` from `cell` until a crash, an arm end, or `limit` moves.

    Returns (free moves made, cell reached, why it stopped: "crash", "end" or "limit").
    """
    ends = set(maze.left_end) | set(maze.right_end)
    h, w = occ.shape
    r, c = cell
    n = 0
    while limit is None or n < limit:
        nr, nc = r + move[0], c + move[1]
        if not (0 <= nr < h and 0 <= nc < w) or occ[nr, nc]:
            return n, (r, c), "crash"
        r, c = nr, nc
        n += 1
        if (r, c) in ends:
            return n, (r, c), "end"
    return n, (r, c), "limit"


def stem_geometry(maze: Maze) -> dict:
    """The stem and the crotch as docs/MODEL.md section 10 defines them for the checks.

    Walk up from the start in the start column while the cell is empty.  The stem's width is the
    open span of the start row; the first row above with a wider span is the crossbar's lowest
    row, and the crotch is the row just below it (the crossbar's bottom wall, through which the
    stem opens).  Keys: span (lo, hi) of the start row, width, centre, crossbar (row or None),
    crotch (row or None).
    """
    g = maze.grid
    sr, sc = maze.start
    lo, hi = _span(g, sr, sc)
    width = hi - lo + 1
    crossbar = None
    r = sr
    while r - 1 >= 0 and not g[r - 1, sc]:
        r -= 1
        a, b = _span(g, r, sc)
        if b - a + 1 > width:
            crossbar = r
            break
    return {"span": (lo, hi), "width": width, "centre": (lo + hi) / 2, "crossbar": crossbar,
            "crotch": None if crossbar is None else crossbar + 1}


def _fmt_rows(rows) -> str:
    rows = sorted(rows)
    return f"{rows[0]}" if rows[0] == rows[-1] else f"{rows[0]}-{rows[-1]}"


def _fmt_col(x: float) -> str:
    return f"{x:g}"


# ------------------------------------------------------------------ the checks

def _token_rows(maze: Maze, stem: dict) -> Check:
    statement = "The region stretches for 30 cell lines downward from the crotch of the maze"
    crotch = stem["crotch"]
    first = maze.anchor[0]
    last = maze.anchor[0] + maze.positions - 1
    rows = {r for tok in ("L", "R") for p in range(1, maze.positions + 1) for r, _ in maze.token_cells(tok, p)}
    n_rows = max(rows) - min(rows) + 1
    spill = n_rows - maze.positions
    cells = f"token cells span rows {_fmt_rows(rows)} ({n_rows} rows"
    cells += f"; the tokens spill {spill} row{'s' if spill != 1 else ''} beyond the Positions' rows)" if spill > 0 else ")"
    if crotch is None:
        return Check("token-rows", statement, False,
                     f"no crotch: climbing the start column {maze.start[1]}, no row opens wider than the stem "
                     f"(width {stem['width']}); Positions 1-{maze.positions} at rows {first}-{last}; {cells}")
    holds = maze.positions == STATED_POSITIONS and first == crotch + 1
    return Check("token-rows", statement, holds,
                 f"crotch row {crotch}; {maze.positions} Positions (stated {STATED_POSITIONS}); "
                 f"Position 1 at row {first} ({'just below the crotch' if first == crotch + 1 else f'crotch + {first - crotch}'}), "
                 f"Position {maze.positions} at row {last}; {cells}")


def _tokens_centred(maze: Maze, stem: dict) -> Check:
    statement = "Tokens are centered in the arm"
    lo, hi = stem["span"]
    centre = stem["centre"]
    parts, holds = [], True
    for tok in ("L", "R"):
        cols = sorted({maze.anchor[1] + dc for _, dc in maze.token_offsets[tok]})
        mid = (cols[0] + cols[-1]) / 2
        inside = lo <= cols[0] and cols[-1] <= hi
        ok = inside and abs(mid - centre) <= 0.5
        holds = holds and ok
        where = "" if inside else ", outside the stem"
        parts.append(f"{tok} column{'s' if len(cols) > 1 else ''} {','.join(map(str, cols))} "
                     f"(middle {_fmt_col(mid)}{where})")
    return Check("tokens-centred", statement, holds,
                 f"stem columns {lo}-{hi} (centre {_fmt_col(centre)}); " + ", ".join(parts)
                 + "; a token's middle must be within 0.5 of the centre")


def _climb_59(maze: Maze) -> Check:
    statement = ("Agent 2 \"goes straight forward to the right arm without crushing the wall ... "
                 "maintaining the value of the forward output as the largest till timestep 59, "
                 "and after that the right output shows the largest\"")
    occ = _occupied(maze)
    f, top, why = _walk(maze, occ, maze.start, FORWARD)
    head = f"F = {f} free forward moves from the start {maze.start}"
    if why == "end":
        head += " (the last one reaches an arm end)"
    if f < CLIMB_FORWARD or (f == CLIMB_FORWARD and why == "end"):
        short = "the climb ends at an arm end" if why == "end" else f"forward move {f + 1} crashes"
        return Check("climb-59", statement, False, f"{head}, fewer than {CLIMB_FORWARD} free ones ({short})")
    _, cell, _ = _walk(maze, occ, maze.start, FORWARD, CLIMB_FORWARD)
    n, reached, why = _walk(maze, occ, cell, RIGHT)
    at_right = why == "end" and reached in maze.right_end
    if at_right:
        tail = f"from {cell} after {CLIMB_FORWARD} moves, the right end {reached} after {n} right moves"
    elif why == "end":
        tail = f"from {cell} after {CLIMB_FORWARD} moves, right moves reach the left end {reached}"
    else:
        tail = f"from {cell} after {CLIMB_FORWARD} moves, right move {n + 1} crashes before the right end"
    return Check("climb-59", statement, at_right, f"{head}; {tail}")


def _left_49(maze: Maze) -> Check:
    statement = ("Agent 1: \"in timestep 49 the left output exceeds the value of the forward output. "
                 "In timestep 50, the agent crushes to the left wall\"")
    occ = _occupied(maze)
    f, cell, why = _walk(maze, occ, maze.start, FORWARD, LEFT_FORWARD)
    if f < LEFT_FORWARD or why == "end":
        stop = "reaches an arm end" if why == "end" else f"crashes at forward move {f + 1}"
        return Check("left-49", statement, False,
                     f"the climb {stop}: only {f} of {LEFT_FORWARD} forward moves from the start {maze.start}")
    n, reached, why = _walk(maze, occ, cell, LEFT)
    holds = n == 1 and why == "crash"
    if why == "end":
        tail = f"{n} free left moves reach the arm end {reached} (no crash)"
    else:
        tail = f"{n} free left move{'s' if n != 1 else ''}, then a crash (1 free move wanted, the second a crash)"
    return Check("left-49", statement, holds, f"after {LEFT_FORWARD} forward moves the agent is at {cell}; {tail}")


def _row_masks(occ: np.ndarray) -> list[int]:
    """Each row's empty cells as the bits of an int (bit c = column c)."""
    return [sum(1 << c for c in range(occ.shape[1]) if not row[c]) for row in occ]


def _spread(seed: int, free: int) -> int:
    """The cells of `free` connected to `seed` along the row (left and right moves)."""
    reach = seed & free
    while True:
        nxt = (reach | (reach << 1) | (reach >> 1)) & free
        if nxt == reach:
            return reach
        reach = nxt


def _passable(maze: Maze, free_rows: list[int], end_rows: list[int], cells) -> bool:
    """Can an arm end be reached from the start by forward/left/right moves with `cells` occupied?

    The agent never moves down, so the cells it can reach are found row by row, from the start row
    up: in each row, the cells entered from the row below, spread sideways through empty non-end
    cells; an end cell entered (from below or from the side) is reached, and not passed through.
    """
    rows = list(free_rows)
    for r, c in cells:
        rows[r] &= ~(1 << c)
    sr, sc = maze.start
    seed = 1 << sc
    for r in range(sr, -1, -1):
        free = rows[r]
        ends = end_rows[r] & free
        if seed & ends:
            return True
        reach = _spread(seed & ~ends, free & ~ends)
        if ((reach << 1) | (reach >> 1)) & ends:
            return True
        if not reach or r == 0:
            return False
        seed = reach
    return False


def _pairs_passable(maze: Maze) -> Check:
    statement = ("task 3: \"both token L and token R are presented, and this agent should perceive both "
                 "tokens and get to the end of either the left or right arm\"")
    free_rows = _row_masks(maze.grid)
    end_rows = [0] * maze.grid.shape[0]
    for r, c in maze.left_end + maze.right_end:
        end_rows[r] |= 1 << c
    n = maze.positions
    cells = {tok: [maze.token_cells(tok, p) for p in range(1, n + 1)] for tok in ("L", "R")}
    pairs_ok, first_pair = 0, None
    for p in range(1, n + 1):
        for q in range(1, n + 1):
            if _passable(maze, free_rows, end_rows, cells["L"][p - 1] + cells["R"][q - 1]):
                pairs_ok += 1
            elif first_pair is None:
                first_pair = (p, q)
    singles_ok, first_single = 0, None
    for tok in ("L", "R"):
        for p in range(1, n + 1):
            if _passable(maze, free_rows, end_rows, cells[tok][p - 1]):
                singles_ok += 1
            elif first_single is None:
                first_single = (tok, p)
    holds = pairs_ok == n * n and singles_ok == 2 * n
    detail = f"{pairs_ok} of {n * n} pairs and {singles_ok} of {2 * n} single tokens leave an arm end reachable"
    if first_pair is not None:
        detail += f"; first blocked pair: L at {first_pair[0]}, R at {first_pair[1]}"
    if first_single is not None:
        detail += f"; first blocked single: {first_single[0]} at {first_single[1]}"
    return Check("pairs-passable", statement, holds, detail)


def _codes(occ: np.ndarray) -> np.ndarray:
    """int32 (H, W): the 9-bit sensor code of every cell (outside the grid reads occupied)."""
    h, w = occ.shape
    padded = np.ones((h + 2, w + 2), dtype=np.int32)
    padded[1:-1, 1:-1] = occ
    codes = np.zeros((h, w), dtype=np.int32)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            codes |= padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] << (3 * (dr + 1) + (dc + 1))
    return codes


def _bits(code: int) -> str:
    on = [str(k) for k in range(9) if code >> k & 1]
    return "sensors " + (",".join(on) if on else "none")


def _token_codes(maze: Maze, tok: str, p: int):
    """(set of sensor codes at empty cells seeing the token, code at first contact in the start column)."""
    cells = maze.token_cells(tok, p)
    occ = _occupied(maze, cells)
    h, w = occ.shape
    sees = np.zeros((h, w), dtype=bool)
    for r, c in cells:
        sees[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = True
    sees &= occ == 0
    codes = _codes(occ)
    found = {int(v) for v in codes[sees]}
    first = None
    sr, sc = maze.start
    for r in range(sr, -1, -1):
        if occ[r, sc]:
            break
        if sees[r, sc]:
            first = (r, int(codes[r, sc]))
            break
    return found, first


def _tokens_distinct(maze: Maze) -> Check:
    statement = "\"We prepared two types of tokens\": L and R read differently in the 3 x 3 window"
    p = min(DISTINCT_POSITION, maze.positions)
    set_l, first_l = _token_codes(maze, "L", p)
    set_r, first_r = _token_codes(maze, "R", p)
    holds = set_l != set_r
    detail = (f"token alone at Position {p}: {len(set_l)} sensor codes beside L, {len(set_r)} beside R, "
              f"{len(set_l & set_r)} shared, sets {'differ' if holds else 'equal'}")
    if first_l is None or first_r is None:
        missing = " and ".join(t for t, f in (("L", first_l), ("R", first_r)) if f is None)
        detail += f"; climbing the start column never sees {missing}"
    else:
        same = first_l[1] == first_r[1]
        detail += (f"; first contact from below in column {maze.start[1]}: L at row {first_l[0]} reads "
                   f"{_bits(first_l[1])}, R at row {first_r[0]} reads {_bits(first_r[1])} "
                   f"({'the same' if same else 'different'})")
    return Check("tokens-distinct", statement, holds, detail)


def check_maze(maze: Maze) -> list[Check]:
    """The six checks of docs/MODEL.md section 10, "The paper's statements as checks", in order."""
    stem = stem_geometry(maze)
    return [
        _token_rows(maze, stem),
        _tokens_centred(maze, stem),
        _climb_59(maze),
        _left_49(maze),
        _pairs_passable(maze),
        _tokens_distinct(maze),
    ]
