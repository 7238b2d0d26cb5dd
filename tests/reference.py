"""Slow, literal reference implementation of the T-maze agent (docs/MODEL.md, sections 1-6, after the project's model spec).

Independent of the project's packages on purpose: pure Python (plus numpy only to accept array
inputs).  All network arithmetic uses plain Python float64 values in plain lists, in exactly the
order pinned down by the spec's "Reference arithmetic" paragraph, so that the result is ground
truth for a fast kernel:

* pre-activation = bias, then ``a += w[i][j] * x[j]`` for j = 0, 1, ...
* ``g(a) = 1.0 / (1.0 + math.exp(-beta * a))``; an OverflowError from ``math.exp`` means the
  result is exactly 0.0 (underflow of ``math.exp`` already gives exactly 1.0), never a warning.
* ``h'[k] = (1.0 - mu) * s[k] + mu * h[k]`` for k < 9, ``h'[k] = h[k]`` otherwise.
* plasticity for rows 0..8 only: ``e = eta[i] * (s[i] - h[i])`` once per row, then
  ``W1[i][j] += e * x[j]`` with the x used for h.

Conventions beyond the spec (only matter for custom mazes): a cell outside the grid counts as
occupied, both for the sensors and for movement.
"""

import math

import numpy as np

# ---------------------------------------------------------------------------------------------
# Constants (spec sections 1-5)
# ---------------------------------------------------------------------------------------------
N_ROWS = 56
N_COLS = 27
CENTRE = 13  # centre column C of the stem
START = (54, 13)
BETA = 1.0
MU = 0.3
T_MAX = 500
N_POSITIONS = 30

N_IN = 12  # recurrent inputs x
N_MID = 12  # middle layer h (0..8 sensory, 9..11 hidden)
N_OUT = 15  # outputs o (0..2 motor, 3..14 fed back)
N_SENS = 9

GENOME_NAMES = ("W1", "b1", "W2", "b2", "eta")
GENOME_SIZES = (N_MID * N_IN, N_MID, N_OUT * N_MID, N_OUT, N_SENS)  # 144, 12, 180, 15, 9
GENOME_LEN = sum(GENOME_SIZES)  # 360

DEFAULT_LEFT_ENDS = frozenset((r, 1) for r in (1, 2, 3))
DEFAULT_RIGHT_ENDS = frozenset((r, 25) for r in (1, 2, 3))

# motor index -> (dr, dc): 0 forward (r-1), 1 left (c-1), 2 right (c+1)
MOVES = ((-1, 0), (0, -1), (0, 1))


# ---------------------------------------------------------------------------------------------
# Maze and tokens (sections 1, 2)
# ---------------------------------------------------------------------------------------------
def default_grid():
    """The 56 x 27 default maze: 0 empty, 1 wall.  Fresh list of lists on every call."""
    grid = [[1] * N_COLS for _ in range(N_ROWS)]
    # crossbar interior: rows 1..3, columns 1..25
    for r in range(1, 4):
        for c in range(1, 26):
            grid[r][c] = 0
    # stem interior: rows 4..54 (row 4 is the crotch opening), columns 11..15
    for r in range(4, 55):
        for c in range(11, 16):
            grid[r][c] = 0
    return grid


def _anchor_row(p):
    if isinstance(p, bool) or int(p) != p or not (1 <= int(p) <= N_POSITIONS):
        raise ValueError("token Position must be an integer in 1..%d, got %r" % (N_POSITIONS, p))
    return 4 + int(p)


def token_cells_by_name(left_pos, right_pos):
    """{"L": cells of token L at left_pos, "R": cells of token R at right_pos}; None -> empty set."""
    out = {"L": set(), "R": set()}
    if left_pos is not None:
        r = _anchor_row(left_pos)
        out["L"] = {(r, CENTRE - 1), (r, CENTRE)}
    if right_pos is not None:
        r = _anchor_row(right_pos)
        out["R"] = {(r, CENTRE), (r, CENTRE + 1)}
    return out


def token_cells(left_pos, right_pos):
    """Union of all token cells (a shared cell appears once)."""
    by = token_cells_by_name(left_pos, right_pos)
    return set(by["L"]) | set(by["R"])


# ---------------------------------------------------------------------------------------------
# Genome (section 5)
# ---------------------------------------------------------------------------------------------
def _flat_floats(values):
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel().tolist()]


def flatten_genome(genome):
    """Genome as a list of 360 Python floats.

    Accepts a flat sequence/array of 360 values, or a mapping with the five names
    W1, b1, W2, b2, eta (any array shapes with the right number of elements).
    """
    if hasattr(genome, "keys"):
        flat = []
        for name, size in zip(GENOME_NAMES, GENOME_SIZES):
            part = _flat_floats(genome[name])
            if len(part) != size:
                raise ValueError("genome part %s has %d values, expected %d" % (name, len(part), size))
            flat.extend(part)
        return flat
    flat = _flat_floats(genome)
    if len(flat) != GENOME_LEN:
        raise ValueError("genome has %d values, expected %d" % (len(flat), GENOME_LEN))
    return flat


def unpack_genome(genome):
    """(W1 12x12, b1 12, W2 15x12, b2 15, eta 9) as fresh nested Python lists of floats."""
    g = flatten_genome(genome)
    pos = 0
    W1 = []
    for i in range(N_MID):
        W1.append(g[pos:pos + N_IN])
        pos += N_IN
    b1 = g[pos:pos + N_MID]
    pos += N_MID
    W2 = []
    for i in range(N_OUT):
        W2.append(g[pos:pos + N_MID])
        pos += N_MID
    b2 = g[pos:pos + N_OUT]
    pos += N_OUT
    eta = g[pos:pos + N_SENS]
    pos += N_SENS
    assert pos == GENOME_LEN
    return W1, b1, W2, b2, eta


def pack_genome(W1, b1, W2, b2, eta):
    """Inverse of unpack_genome: flat list of 360 floats in spec order."""
    flat = []
    for row in W1:
        flat.extend(float(v) for v in row)
    flat.extend(float(v) for v in b1)
    for row in W2:
        flat.extend(float(v) for v in row)
    flat.extend(float(v) for v in b2)
    flat.extend(float(v) for v in eta)
    if len(flat) != GENOME_LEN:
        raise ValueError("packed genome has %d values, expected %d" % (len(flat), GENOME_LEN))
    return flat


# ---------------------------------------------------------------------------------------------
# Network (section 4)
# ---------------------------------------------------------------------------------------------
def sigmoid(a, beta=BETA):
    """g(a) = 1/(1+exp(-beta*a)), saturating quietly to exactly 0.0 / 1.0."""
    z = -beta * a
    try:
        ez = math.exp(z)
    except OverflowError:
        return 0.0
    return 1.0 / (1.0 + ez)


def network_step(W1, b1, W2, b2, eta, x, s, beta=BETA, mu=MU):
    """Steps 2-5 of section 4.  Mutates W1 (rows 0..8) in place; returns (o, h, h_prime).

    x: list of 12 floats (inputs used for h); s: list of 9 sensor bits (0/1).
    """
    # 2. h = g(W1 x + b1)
    h = []
    for i in range(N_MID):
        a = b1[i]
        row = W1[i]
        for j in range(N_IN):
            a += row[j] * x[j]
        h.append(sigmoid(a, beta))
    # 3. h'
    hp = []
    for k in range(N_MID):
        if k < N_SENS:
            hp.append((1.0 - mu) * float(s[k]) + mu * h[k])
        else:
            hp.append(h[k])
    # 4. o = g(W2 h' + b2)
    o = []
    for i in range(N_OUT):
        a = b2[i]
        row = W2[i]
        for j in range(N_MID):
            a += row[j] * hp[j]
        o.append(sigmoid(a, beta))
    # 5. plasticity, rows 0..8 only, with the x used in step 2
    for i in range(N_SENS):
        e = eta[i] * (float(s[i]) - h[i])
        row = W1[i]
        for j in range(N_IN):
            row[j] += e * x[j]
    return o, h, hp


def argmax_motor(o):
    """Index of the largest of o[0], o[1], o[2]; ties go to the lowest index."""
    best = 0
    for k in (1, 2):
        if o[k] > o[best]:
            best = k
    return best


# ---------------------------------------------------------------------------------------------
# Episode (sections 3, 4)
# ---------------------------------------------------------------------------------------------
CRASH_COUNTS = ("per-step", "per-contact")  # the crash count's readings (docs/MODEL.md section 9)
GATES = ("each-positive", "sum-positive", "each-arrival")  # the task-3 gate's readings


def run_episode(genome, left_pos=None, right_pos=None, x0=None, T=T_MAX, grid=None, start=START,
                left_ends=None, right_ends=None, L_cells=None, R_cells=None, beta=BETA, mu=MU,
                crashes="per-step"):
    """Run one episode; returns a dict (see module docstring of the task / spec section 3-4).

    crashes: "per-step" counts every refused move; "per-contact" only a refused move whose step
    before was not refused (a run of refused moves against a wall is one crash).

    Keys: judgment ("left"|"right"|"none"), steps, crashes, perceived {"L","R"},
    positions (start first, then one per step), motor ([o0, o1, o2] per step).
    """
    W1, b1, W2, b2, eta = unpack_genome(genome)
    if x0 is None:
        x = [0.5] * N_IN
    else:
        x = _flat_floats(x0)
        if len(x) != N_IN:
            raise ValueError("x0 must have %d values" % N_IN)

    if grid is None:
        grid = default_grid()
    n_rows = len(grid)
    n_cols = len(grid[0]) if n_rows else 0
    left_ends = set(DEFAULT_LEFT_ENDS if left_ends is None else (tuple(c) for c in left_ends))
    right_ends = set(DEFAULT_RIGHT_ENDS if right_ends is None else (tuple(c) for c in right_ends))

    by_name = token_cells_by_name(left_pos if L_cells is None else None,
                                  right_pos if R_cells is None else None)
    cells_L = by_name["L"] if L_cells is None else {tuple(c) for c in L_cells}
    cells_R = by_name["R"] if R_cells is None else {tuple(c) for c in R_cells}
    tokens = cells_L | cells_R

    def occupied(r, c):
        if r < 0 or r >= n_rows or c < 0 or c >= n_cols:
            return True
        return grid[r][c] != 0 or (r, c) in tokens

    if crashes not in CRASH_COUNTS:
        raise ValueError("crashes must be one of %s, got %r" % (", ".join(CRASH_COUNTS), crashes))
    r, c = int(start[0]), int(start[1])
    positions = [(r, c)]
    motor = []
    perceived = {"L": False, "R": False}
    n_crashes = 0
    refused_before = False
    steps = 0
    judgment = "none"

    for _t in range(int(T)):
        steps += 1
        # 1. sensors, and perception at the start of the step
        s = []
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                cell = (r + dr, c + dc)
                s.append(1 if occupied(cell[0], cell[1]) else 0)
                if cell in cells_L:
                    perceived["L"] = True
                if cell in cells_R:
                    perceived["R"] = True
        # 2-5. network and plasticity
        o, _h, _hp = network_step(W1, b1, W2, b2, eta, x, s, beta, mu)
        motor.append([o[0], o[1], o[2]])
        # 6. move
        dr, dc = MOVES[argmax_motor(o)]
        nr, nc = r + dr, c + dc
        refused = occupied(nr, nc)
        if refused:
            if crashes == "per-step" or not refused_before:
                n_crashes += 1
        else:
            r, c = nr, nc
        refused_before = refused
        positions.append((r, c))
        # 7. feedback
        x = o[3:15]
        # 8. arm ends
        if (r, c) in left_ends:
            judgment = "left"
            break
        if (r, c) in right_ends:
            judgment = "right"
            break

    return {
        "judgment": judgment,
        "steps": steps,
        "crashes": n_crashes,
        "perceived": perceived,
        "positions": positions,
        "motor": motor,
    }


# ---------------------------------------------------------------------------------------------
# Score (section 6)
# ---------------------------------------------------------------------------------------------
def score_trial(task, result):
    task = int(task)
    perceived = result["perceived"]
    judgment = result["judgment"]
    if task == 1:
        seen = perceived["L"]
        correct = judgment == "left"
    elif task == 2:
        seen = perceived["R"]
        correct = judgment == "right"
    elif task == 3:
        seen = perceived["L"] and perceived["R"]
        correct = judgment in ("left", "right")
    else:
        raise ValueError("task must be 1, 2 or 3, got %r" % (task,))
    score = 0
    if seen:
        score += 50
    if correct:
        score += 100
    score -= 5 * int(result["crashes"])
    return score


def gate_open(gate, t1, t2, arrived_left, arrived_right):
    """Whether task 3 is run, by the gate's reading of "The agent can proceed to task 3 only if
    the score of task 1 and task 2 exceeds 0"."""
    if gate == "each-positive":
        return t1 > 0 and t2 > 0
    if gate == "sum-positive":
        return t1 + t2 > 0
    if gate == "each-arrival":
        return arrived_left and arrived_right
    raise ValueError("gate must be one of %s, got %r" % (", ".join(GATES), gate))


def evaluate_genome(genome, task1_positions, task2_positions, task3_pairs, gate="each-positive", **episode_kwargs):
    """Fitness of one genome on one set of arrangements: {"task1", "task2", "task3", "total"}.

    episode_kwargs (e.g. T, x0, crashes) are passed to run_episode.  Task 3 runs only through
    the gate (`gate_open`: by default task1 > 0 and task2 > 0); otherwise it scores 0.
    """
    flat = flatten_genome(genome)
    t1 = 0
    arrived_left = arrived_right = False
    for p in task1_positions:
        res = run_episode(flat, left_pos=p, right_pos=None, **episode_kwargs)
        t1 += score_trial(1, res)
        arrived_left = arrived_left or res["judgment"] == "left"
    t2 = 0
    for p in task2_positions:
        res = run_episode(flat, left_pos=None, right_pos=p, **episode_kwargs)
        t2 += score_trial(2, res)
        arrived_right = arrived_right or res["judgment"] == "right"
    t3 = 0
    if gate_open(gate, t1, t2, arrived_left, arrived_right):
        for pl, pr in task3_pairs:
            t3 += score_trial(3, run_episode(flat, left_pos=pl, right_pos=pr, **episode_kwargs))
    return {"task1": t1, "task2": t2, "task3": t3, "total": t1 + t2 + t3}
