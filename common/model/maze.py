"""The T-maze as plain data: grid, start, arm ends and token stamps (docs/MODEL.md sections 1-2).

A maze is built in code (`builtin_maze()`: the maze of the model spec, stem5-climb53-pair), shipped
with the project under a name (`shipped_maze(name)`, files in common/model/mazes/; DEFAULT_MAZE is
a new run's) or read from any text file (`load_maze(path)`), whose format is documented in
docs/MODEL.md section 10.  Every maze is validated when it is built.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.textfile import read_text

from .constants import POSITIONS
from .params import MAX_POSITIONS

NO_TOKEN = 0  # a Position of 0 means "this token is absent"

MAZE_DIR = Path(__file__).resolve().parent / "mazes"  # the shipped mazes, <name>.maze
BUILTIN_MAZE = "stem5-climb53-pair"  # the maze built in code: the model spec's, the default until issue 17
DEFAULT_MAZE = "stem3-climb60-bar"  # a new run's maze: issue 17's verdict (docs/MODEL.md section 1)

# Motor directions: forward, left, right (maze directions, no heading).
MOVES = ((-1, 0), (0, -1), (0, 1))


class MazeError(ValueError):
    """A maze (file or data) that cannot be used, with the reason."""


@dataclass(frozen=True)
class Maze:
    """A validated maze.

    grid: uint8 (H, W), 1 = occupied (wall), 0 = empty; tokens are not part of it.
    start: (r, c) where every episode begins.
    left_end / right_end: cells where an episode ends with that judgment.
    token_offsets: {"L": ((dr, dc), ...), "R": ...} cells of each token relative to its anchor.
    anchor: (row of Position 1, anchor column); Position p has anchor row anchor[0] + p - 1.
    positions: number of Positions (1..positions).
    """

    grid: np.ndarray
    start: tuple[int, int]
    left_end: tuple[tuple[int, int], ...]
    right_end: tuple[tuple[int, int], ...]
    token_offsets: dict = field(default_factory=dict)
    anchor: tuple[int, int] = (5, 13)
    positions: int = POSITIONS
    name: str = "maze"

    def __post_init__(self):
        validate(self)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.grid.shape)

    def token_cells(self, token: str, position: int) -> list[tuple[int, int]]:
        """Cells occupied by `token` ("L" or "R") at `position` (1..positions); [] for 0."""
        if position == NO_TOKEN:
            return []
        if not 1 <= position <= self.positions:
            raise MazeError(f"token {token} Position {position} is outside 1..{self.positions}")
        row = self.anchor[0] + position - 1
        return [(row + dr, self.anchor[1] + dc) for dr, dc in self.token_offsets[token]]

    def end_map(self) -> np.ndarray:
        """int8 (H, W): 0 no end, 1 left end, 2 right end."""
        m = np.zeros(self.grid.shape, dtype=np.int8)
        for r, c in self.left_end:
            m[r, c] = 1
        for r, c in self.right_end:
            m[r, c] = 2
        return m

    def wall_codes(self) -> np.ndarray:
        """int32 (H, W): 9-bit sensor code of walls around each cell (bit k = sensor k)."""
        h, w = self.grid.shape
        codes = np.zeros((h, w), dtype=np.int32)
        padded = np.ones((h + 2, w + 2), dtype=np.int32)
        padded[1:-1, 1:-1] = self.grid
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                k = 3 * (dr + 1) + (dc + 1)
                codes |= padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] << k
        return codes

    def offsets_array(self) -> tuple[np.ndarray, np.ndarray]:
        """(offsets int32 (2, K, 2), counts int32 (2,)) for tokens L (0) and R (1)."""
        k = max(len(self.token_offsets["L"]), len(self.token_offsets["R"]))
        off = np.zeros((2, k, 2), dtype=np.int32)
        cnt = np.zeros(2, dtype=np.int32)
        for t, name in enumerate(("L", "R")):
            cells = self.token_offsets[name]
            cnt[t] = len(cells)
            for i, (dr, dc) in enumerate(cells):
                off[t, i] = (dr, dc)
        return off, cnt

    def to_json(self, left: int = NO_TOKEN, right: int = NO_TOKEN) -> dict:
        """The shape printed by `coordinator maze --json`."""
        return {
            "grid": self.grid.astype(int).tolist(),
            "start": list(self.start),
            "left_end": [list(c) for c in self.left_end],
            "right_end": [list(c) for c in self.right_end],
            "token_cells": {
                "L": [list(c) for c in self.token_cells("L", left)],
                "R": [list(c) for c in self.token_cells("R", right)],
            },
        }

    def render(self, left: int = NO_TOKEN, right: int = NO_TOKEN, path=()) -> list[str]:
        """ASCII drawing (RENDER_LEGEND): '#' wall, '.' empty, '<' / '>' a left / right arm end (as
        maze files write them), 'L'/'R' token, 'X' both, '*' path, 'S' start."""
        rows = [["#" if v else "." for v in row] for row in self.grid]
        for r, c in path:
            rows[r][c] = "*"
        for cells, mark in ((self.left_end, "<"), (self.right_end, ">")):
            for r, c in cells:
                if rows[r][c] == ".":
                    rows[r][c] = mark
        lc = set(self.token_cells("L", left))
        rc = set(self.token_cells("R", right))
        for r, c in lc | rc:
            rows[r][c] = "X" if (r, c) in lc and (r, c) in rc else ("L" if (r, c) in lc else "R")
        sr, sc = self.start
        rows[sr][sc] = "S"
        return ["".join(r) for r in rows]


RENDER_LEGEND = "# wall, . free, < > the left and right arm ends, L R tokens (X both), S start, * the path"


def validate(maze: Maze) -> None:
    """Raise MazeError unless the maze is usable: closed walls, start inside, ends reachable."""
    g = maze.grid
    if not isinstance(g, np.ndarray) or g.ndim != 2 or g.shape[0] < 3 or g.shape[1] < 3:
        raise MazeError("the grid must be a 2-D array of at least 3x3 cells")
    if not np.isin(g, (0, 1)).all():
        raise MazeError("grid cells must be 0 (empty) or 1 (occupied)")
    if not (g[0].all() and g[-1].all() and g[:, 0].all() and g[:, -1].all()):
        raise MazeError("the maze is not closed: every border cell must be a wall")
    h, w = g.shape

    def inside(cell, what):
        r, c = cell
        if not (0 <= r < h and 0 <= c < w):
            raise MazeError(f"{what} {cell} is outside the {h}x{w} grid")
        if g[r, c]:
            raise MazeError(f"{what} {cell} is a wall cell")

    inside(maze.start, "start")
    if not maze.left_end or not maze.right_end:
        raise MazeError("the maze needs at least one left end and one right end")
    for cell in maze.left_end:
        inside(cell, "left end")
    for cell in maze.right_end:
        inside(cell, "right end")
    if set(maze.left_end) & set(maze.right_end):
        raise MazeError("a cell cannot be both a left end and a right end")
    if maze.start in maze.left_end or maze.start in maze.right_end:
        raise MazeError("the start cannot be an arm end")
    if set(maze.token_offsets) != {"L", "R"} or not maze.token_offsets["L"] or not maze.token_offsets["R"]:
        raise MazeError("both tokens L and R need at least one cell")
    if not 1 <= maze.positions <= MAX_POSITIONS:
        raise MazeError(f"a maze has 1..{MAX_POSITIONS} token Positions, not {maze.positions}")
    ends = set(maze.left_end) | set(maze.right_end)
    for name in ("L", "R"):
        for p in range(1, maze.positions + 1):
            for cell in maze.token_cells(name, p):
                r, c = cell
                if not (0 <= r < h and 0 <= c < w) or g[r, c]:
                    raise MazeError(f"token {name} at Position {p} covers {cell}, which is not an empty cell")
                if cell == maze.start or cell in ends:
                    raise MazeError(f"token {name} at Position {p} covers the start or an arm end {cell}")
    # Reachability without tokens, by the agent's own moves (forward, left, right; never back).
    seen = {maze.start}
    todo = [maze.start]
    while todo:
        r, c = todo.pop()
        if (r, c) in ends:
            continue  # an episode stops at an end
        for dr, dc in MOVES:
            nxt = (r + dr, c + dc)
            if not g[nxt] and nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    for side, cells in (("left", maze.left_end), ("right", maze.right_end)):
        if not any(cell in seen for cell in cells):
            raise MazeError(f"no {side} end can be reached from the start by forward/left/right moves")


def builtin_maze() -> Maze:
    """The model spec's maze (stem5-climb53-pair, docs/MODEL.md section 1), built in code."""
    h, w = 56, 27
    grid = np.ones((h, w), dtype=np.uint8)
    grid[1:4, 1:26] = 0  # crossbar interior: rows 1..3, columns 1..25
    grid[4:55, 11:16] = 0  # stem interior: columns 11..15, rows 4..54 (through the crotch row 4)
    return Maze(
        grid=grid,
        start=(54, 13),
        left_end=tuple((r, 1) for r in range(1, 4)),
        right_end=tuple((r, 25) for r in range(1, 4)),
        token_offsets={"L": ((0, -1), (0, 0)), "R": ((0, 0), (0, 1))},
        anchor=(5, 13),
        positions=POSITIONS,
        name=BUILTIN_MAZE,
    )


def shipped_names() -> list[str]:
    """The names of the mazes shipped in common/model/mazes/, sorted."""
    return sorted(p.stem for p in MAZE_DIR.glob("*.maze"))


def shipped_maze(name: str) -> Maze:
    """The shipped maze called `name` (the built-in one is built in code; its file is the same maze)."""
    if name == BUILTIN_MAZE:
        return builtin_maze()
    if name not in shipped_names():
        raise MazeError(f"no shipped maze called {name!r} (shipped: {', '.join(shipped_names())})")
    return load_maze(MAZE_DIR / f"{name}.maze")


# ---------------------------------------------------------------- text files

def parse_maze(text: str, name: str = "maze") -> Maze:
    """Parse the maze text format (docs/MODEL.md section 10; the files in common/model/mazes/).

    Grid lines use '#' wall, '.' empty, 'S' start, '<' left end, '>' right end.  Settings lines:
    `token L: dr,dc dr,dc ...`, `token R: ...`, `anchor: ROW COL` (anchor of Position 1),
    `positions: N`.  Lines starting with ';' are comments; blank lines are ignored.
    """
    grid_rows: list[str] = []
    settings: dict[str, str] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.rstrip()
        if not line.strip() or line.lstrip().startswith(";"):
            continue
        if ":" in line:
            key, _, value = line.partition(":")
            key = " ".join(key.split()).lower()
            if key not in ("token l", "token r", "anchor", "positions"):
                raise MazeError(f"{name}, line {lineno}: unknown setting {key!r}")
            settings[key] = value.strip()
            continue
        bad = set(line) - set("#.S<>")
        if bad:
            raise MazeError(f"{name}, line {lineno}: unexpected characters {''.join(sorted(bad))!r}")
        grid_rows.append(line)
    if not grid_rows:
        raise MazeError(f"{name}: no grid lines")
    widths = {len(r) for r in grid_rows}
    if len(widths) != 1:
        raise MazeError(f"{name}: grid rows have different lengths {sorted(widths)}")
    grid = np.array([[1 if ch == "#" else 0 for ch in row] for row in grid_rows], dtype=np.uint8)
    starts = [(r, c) for r, row in enumerate(grid_rows) for c, ch in enumerate(row) if ch == "S"]
    if len(starts) != 1:
        raise MazeError(f"{name}: the grid needs exactly one start 'S' (found {len(starts)})")
    left = tuple((r, c) for r, row in enumerate(grid_rows) for c, ch in enumerate(row) if ch == "<")
    right = tuple((r, c) for r, row in enumerate(grid_rows) for c, ch in enumerate(row) if ch == ">")
    for key in ("token l", "token r", "anchor", "positions"):
        if key not in settings:
            raise MazeError(f"{name}: missing setting '{key}:'")

    def ints(value: str, key: str, n=None) -> list[int]:
        try:
            out = [int(v) for v in value.replace(",", " ").split()]
        except ValueError:
            raise MazeError(f"{name}: setting '{key}' must hold integers, got {value!r}") from None
        if n is not None and len(out) != n:
            raise MazeError(f"{name}: setting '{key}' needs {n} integers, got {value!r}")
        return out

    offsets = {}
    for tok in ("L", "R"):
        key = f"token {tok.lower()}"
        cells = settings[key].split()
        try:
            offsets[tok] = tuple(tuple(int(v) for v in cell.split(",")) for cell in cells)
        except ValueError:
            raise MazeError(f"{name}: '{key}' must list cells as dr,dc pairs, got {settings[key]!r}") from None
        if not offsets[tok] or any(len(c) != 2 for c in offsets[tok]):
            raise MazeError(f"{name}: '{key}' must list cells as dr,dc pairs, got {settings[key]!r}")
    anchor = tuple(ints(settings["anchor"], "anchor", 2))
    (positions,) = ints(settings["positions"], "positions", 1)
    return Maze(grid=grid, start=starts[0], left_end=left, right_end=right,
                token_offsets=offsets, anchor=anchor, positions=positions, name=name)


def format_maze(maze: Maze) -> str:
    """The text format of `parse_maze` (round-trips)."""
    rows = [["#" if v else "." for v in row] for row in maze.grid]
    for r, c in maze.left_end:
        rows[r][c] = "<"
    for r, c in maze.right_end:
        rows[r][c] = ">"
    rows[maze.start[0]][maze.start[1]] = "S"
    lines = [f"; maze {maze.name}: '#' wall, '.' empty, 'S' start, '<' left end, '>' right end"]
    lines += ["".join(r) for r in rows]
    for tok in ("L", "R"):
        lines.append(f"token {tok}: " + " ".join(f"{dr},{dc}" for dr, dc in maze.token_offsets[tok]))
    lines.append(f"anchor: {maze.anchor[0]} {maze.anchor[1]}")
    lines.append(f"positions: {maze.positions}")
    return "\n".join(lines) + "\n"


def load_maze(path: str | Path) -> Maze:
    """The maze in the file `path`, named after the file."""
    return parse_maze(read_text(path, "maze file", MazeError), name=Path(path).name)
