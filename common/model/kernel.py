"""The compiled kernel: many episodes at once, exactly the episodes of docs/MODEL.md section 4.

One compiled core (`_run`) runs every episode the system simulates; three entry points use it:

    run_episodes(genomes, eps, n, maze, net, out)               a batch of given episodes
    run_population(genomes, eps, maze, net, gate, out, scores)  tasks 1-3 of every genome, gated
    run_traced(genome, left, right, x0, maze, net, trace)       one episode, recording its path

`LANES` episodes run side by side in one flat state array (`codegen.py` documents the row
layout), lane innermost, so that the generated network step (`_step.py`) runs as SIMD arithmetic
over lanes.  Each lane holds its own copy of its genome (plastic rows included), so one batch
mixes genomes, tasks and initial inputs.  A lane whose episode ends takes the next waiting
episode; when none is left, the last live lane moves into the hole so live lanes stay packed
(idle lanes keep computing, harmlessly, until the batch is done).  `_run` is the loop over
steps; each part of a step is a helper inlined into it (`inline="always"`), except two compiled
apart: the network step (`lanes_step`, once per step for all lanes: its straight-line body
inlined made numba's own passes, before LLVM, four times slower to compile) and the hole's move
(`_fill_hole`, once per lane at a batch's tail).  A helper called for every lane at every step
takes and returns scalars only (`_motor`, `_move`; the traced run's `_record` aside).  The core
allocates nothing (its groups and scratch come from `_workspace`) and is compiled without
numba's reference counting (docs/MODEL.md section 11 says why).  The entry points hand it
C-contiguous, writable arrays only (`_plain`), so that every caller runs one compiled
specialisation: each one more would cost a machine's first start as long again.

Arithmetic follows the reference order (bias first, then products in order j = 0, 1, ...; no
fused multiply-add).  The one difference from the reference is exp (`fastexp.py`), within about
one unit in the last place.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .jit import VEC, njit
from ._step import CODE0, GENOME0, LANES, O0, ROWS, X0, lanes_step
from .constants import LEFT, NONE, RIGHT, SEEN_L, SEEN_R
from .genome import GENOME_LEN, N_IN, N_SENS


class MazeArrays(NamedTuple):
    """A maze as the kernel reads it."""

    wallcode: np.ndarray  # int32 (H, W): bit k = sensor k sees a wall from this cell
    endmap: np.ndarray  # int8 (H, W): 0, or the judgment of an arm end
    start_r: int
    start_c: int
    tok_off: np.ndarray  # int32 (2, K, 2): cells of token L (0) and R (1) around the anchor
    tok_cnt: np.ndarray  # int32 (2,): cells of each token
    anchor_r: int  # anchor row of Position 1
    anchor_c: int
    positions: int


class Net(NamedTuple):
    """The episode's parameters."""

    t_max: int
    beta: float
    mu: float
    per_contact: int  # the crash count (CRASH_COUNTS): 0 every refused move, 1 those not preceded by one


class Episodes(NamedTuple):
    """Episode e: genome index, Position of token L and R (0 absent), initial inputs.  In
    population mode the kernel appends task-3 episodes, so the arrays have room for them."""

    genome: np.ndarray  # int64 (cap,)
    left: np.ndarray  # int64 (cap,)
    right: np.ndarray  # int64 (cap,)
    x0: np.ndarray  # float64 (cap, 12)


class Outcomes(NamedTuple):
    judgment: np.ndarray  # int8 (cap,): NONE, LEFT, RIGHT
    steps: np.ndarray  # int64 (cap,)
    crashes: np.ndarray  # int64 (cap,)
    perceived: np.ndarray  # int8 (cap,): SEEN_L | SEEN_R


class Gate(NamedTuple):
    """Population mode: genome g's episodes g*(k1+k2).. are its k1 task-1 and k2 task-2
    trials; task 3 (left3[g, k], right3[g, k]: each genome's own pairs) is run for genomes
    through the gate (`gate_open` of reading `rule`), with these points (perceive, goal, crash)."""

    k1: int
    k2: int
    left3: np.ndarray  # int64 (N, k3)
    right3: np.ndarray  # int64 (N, k3)
    points: np.ndarray  # int64 (3,)
    rule: int  # the gate's reading: its index in GATES


class Trace(NamedTuple):
    pos: np.ndarray  # int64 (t_max + 1, 2): the cell before every step and after the last
    motor: np.ndarray  # float64 (t_max, 3): the motor outputs of every step


def outcomes(n: int) -> Outcomes:
    return Outcomes(np.zeros(n, np.int8), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int8))



_NO_INT2 = np.zeros((0, 0), dtype=np.int64)
_NO_GATE = Gate(0, 0, _NO_INT2, _NO_INT2, np.zeros(3, dtype=np.int64), 0)
_NO_SCORES = np.zeros((0, 3), dtype=np.int64)
_NO_TRACE = Trace(np.zeros((0, 2), dtype=np.int64), np.zeros((0, 3)))


# ------------------------------------------------------------------------------ entry points

def _plain(x):
    """`x` (an array, or a NamedTuple of arrays and numbers) with every array C-contiguous and
    writable, copied only where it is not: numba compiles `_run` once per combination of array
    layouts and flags, and each specialisation costs as long as the first (tens of seconds)."""
    if isinstance(x, np.ndarray):
        return x if x.flags.c_contiguous and x.flags.writeable else np.array(x, order="C")
    if isinstance(x, tuple):
        return type(x)(*(_plain(v) for v in x))
    return x


def _inputs(genomes, eps, maze, gate):
    return _plain(genomes), _plain(eps), _plain(maze), _plain(gate)


def run_episodes(genomes: np.ndarray, eps: Episodes, n: int, maze: MazeArrays, net: Net, out: Outcomes,
                 share: bool = True) -> tuple[int, int]:
    """Episodes 0..n-1 of `eps` into `out`; returns (agent-steps of the episodes, agent-steps
    simulated: fewer where consecutive episodes of one genome and initial input share a prefix)."""
    genomes, eps, maze, _ = _inputs(genomes, eps, maze, _NO_GATE)
    steps, _, simulated = _run(genomes, eps, n, maze, net, out, _NO_GATE, _NO_SCORES, _NO_TRACE, share,
                               _workspace(eps, n, maze, _NO_GATE, share))
    return steps, simulated


def run_population(genomes: np.ndarray, eps: Episodes, maze: MazeArrays, net: Net, gate: Gate,
                   out: Outcomes, scores: np.ndarray, share: bool = True) -> tuple[int, int, int]:
    """Tasks 1 and 2 of every genome (the first len(genomes) * (k1 + k2) episodes of `eps`),
    then task 3 for the genomes through the gate, all in one batch with one tail.  Adds each
    genome's task scores to `scores` (N, 3).  Returns (agent-steps of the episodes, episodes
    run, agent-steps simulated)."""
    n = genomes.shape[0] * (gate.k1 + gate.k2)
    genomes, eps, maze, gate = _inputs(genomes, eps, maze, gate)
    return _run(genomes, eps, n, maze, net, out, gate, scores, _NO_TRACE, share, _workspace(eps, n, maze, gate, share))


def run_traced(genome: np.ndarray, left: int, right: int, x0: np.ndarray, maze: MazeArrays, net: Net,
               trace: Trace) -> tuple[int, int, int, int]:
    """One episode through the same core, recording into `trace`.
    Returns (judgment, steps, crashes, perceived)."""
    eps = Episodes(np.zeros(1, np.int64), np.array([left], np.int64), np.array([right], np.int64),
                   np.ascontiguousarray(x0, dtype=np.float64).reshape(1, N_IN))
    out = outcomes(1)
    genomes, eps, maze, _ = _inputs(genome.reshape(1, GENOME_LEN), eps, maze, _NO_GATE)
    _run(genomes, eps, 1, maze, net, out, _NO_GATE, _NO_SCORES, trace, False,
         _workspace(eps, 1, maze, _NO_GATE, False))
    return int(out.judgment[0]), int(out.steps[0]), int(out.crashes[0]), int(out.perceived[0])


# ------------------------------------------------------------------------------ the rule

@njit(inline="always")
def trial_score(task, judgment, perceived, crashes, points):
    """The score of one trial (docs/MODEL.md section 6): perceive points if the task's token was
    perceived (task 3: both), goal points at a correct end (task 3: either), crash points per
    crash.  The one definition of the scoring rule."""
    need = SEEN_L if task == 1 else (SEEN_R if task == 2 else SEEN_L | SEEN_R)
    if task == 1:
        correct = judgment == LEFT
    elif task == 2:
        correct = judgment == RIGHT
    else:
        correct = judgment != NONE
    sc = points[2] * crashes
    if perceived & need == need:
        sc += points[0]
    if correct:
        sc += points[1]
    return sc


ARRIVED_1, ARRIVED_2 = 1, 2  # a genome's task-1 trial ended at the left end; its task-2 trial at the right


@njit(inline="always")
def gate_open(rule, task1, task2, arrived):
    """Whether task 3 is run, by the gate's reading `rule` (docs/MODEL.md sections 6 and 9):
    0 each-positive, task 1 > 0 and task 2 > 0; 1 sum-positive, task 1 + task 2 > 0;
    2 each-arrival, a task-1 trial ended at the left end and a task-2 trial at the right end
    (`arrived`: ARRIVED_1 | ARRIVED_2).  The one definition of the gate."""
    if rule == 0:
        return task1 > 0 and task2 > 0
    if rule == 1:
        return task1 + task2 > 0
    return arrived == ARRIVED_1 | ARRIVED_2


@njit(inline="always")
def counted_crash(refused, refused_before, per_contact):
    """Whether a step's refused move counts as a crash (docs/MODEL.md sections 3 and 9): every
    one (per-step), or one whose step before was not refused (per-contact).  The one definition
    of the crash count."""
    if per_contact:
        return refused & (1 - refused_before)
    return refused


# ------------------------------------------------------------------------------ the core

@njit(inline="always")
def _sensor_code(r, c, wallcode, tok_r, tok_c, tok_t, ntok, lane):
    """9-bit occupancy code of the window around (r, c), and perceived flags."""
    code = wallcode[r, c]
    seen = 0
    for m in range(ntok):
        dr = tok_r[m, lane] - r
        dc = tok_c[m, lane] - c
        if -1 <= dr <= 1 and -1 <= dc <= 1:
            code |= 1 << (3 * (dr + 1) + (dc + 1))
            seen |= SEEN_L if tok_t[m, lane] == 0 else SEEN_R
    return code, seen


@njit(inline="always")
def _place_tokens(left, right, maze, tok_r, tok_c, tok_t, lane):
    """Token cells of one episode into column `lane`; returns their number."""
    m = 0
    for t in range(2):
        p = left if t == 0 else right
        if p > 0:
            for k in range(maze.tok_cnt[t]):
                tok_r[m, lane] = maze.anchor_r + p - 1 + maze.tok_off[t, k, 0]
                tok_c[m, lane] = maze.anchor_c + maze.tok_off[t, k, 1]
                tok_t[m, lane] = t
                m += 1
    return m


@njit(inline="always")
def _motor(o0, o1, o2):
    """argmax of the three motor outputs, ties to the lowest index."""
    m = 0
    best = o0
    if o1 > best:
        m = 1
        best = o1
    if o2 > best:
        m = 2
    return m


def _zeros_aligned(n):
    """n zeros starting on a 64-byte boundary. numpy and numba align arrays to 16 or 32 bytes
    only, so half the processes would otherwise run every 512-bit load of the state across two
    cache lines (about 20 % slower: the "two levels" once seen on the test machine)."""
    buf = np.zeros(n + 8)
    skip = ((64 - buf.ctypes.data % 64) % 64) // 8
    return buf[skip:skip + n]


class Lanes(NamedTuple):
    """Per lane: the agent's cell, its counts so far, its sensor code, its episode, its
    episode's token cells; for a trunk, its group and how many of its trials have not branched
    yet; for an episode with kids, their block in `Share.kid_ord`."""

    pos_r: np.ndarray
    pos_c: np.ndarray
    steps: np.ndarray
    crashes: np.ndarray
    refused: np.ndarray  # the lane's last move was refused
    seen: np.ndarray
    code: np.ndarray
    episode: np.ndarray
    ntok: np.ndarray
    tok_r: np.ndarray  # (2 * cells of a token, L)
    tok_c: np.ndarray
    tok_t: np.ndarray
    trunk: np.ndarray  # the lane's group if it runs the group's trunk, else -1
    pend: np.ndarray  # a trunk's trials not branched yet
    kid_a: np.ndarray  # the lane's episode's kids are kid_ord[kid_a:kid_b]
    kid_b: np.ndarray
    gen: np.ndarray  # the genome whose weights the lane holds (-1: none yet)


class Share(NamedTuple):
    """The trunks of a batch (docs/MODEL.md section 11, "Shared prefixes"): group k holds episodes
    start[k]..end[k]-1, consecutive ones of one genome and one initial input; `lo`, `hi` are each
    episode's token rows; `branched` says where an episode is (PENDING on its trunk, KID of one
    of its group's one-token episodes, or handed on); the queue of branches waiting for a lane
    holds each one's episode and the state where it branched.  A kid (a two-token episode whose
    first token in view is the whole of another episode's) follows that episode, its parent,
    until its second token, `xt` at Position `xp` (rows xlo..xhi), enters the window; a parent
    f's kids are kid_ord[kid_a[f]:kid_b[f]]."""

    start: np.ndarray
    end: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    branched: np.ndarray
    snap_x: np.ndarray  # (slots, SNAP): inputs x, then the plastic rows of W1
    snap_i: np.ndarray  # (slots, 7): episode, row, column, steps, crashes, refused, perceived
    ctr: np.ndarray  # queue head, queue length, next group, groups, kids recorded
    kid_ord: np.ndarray
    kid_a: np.ndarray
    kid_b: np.ndarray
    xt: np.ndarray
    xp: np.ndarray
    xlo: np.ndarray
    xhi: np.ndarray
    now: np.ndarray  # scratch: the episodes branching at this step of a trunk
    vin: np.ndarray  # scratch: which of an episode's tokens are in view (1 L, 2 R)


SNAP = N_IN + N_SENS * N_IN  # what a trunk's step changes in the state: x and W1's plastic rows
_HEAD, _QUEUED, _NEXT, _GROUPS, _KIDS = 0, 1, 2, 3, 4
PENDING, KID, HANDED = 0, 2, 1  # where an episode of a group is (Share.branched)


@njit(inline="always")
def _load(lane, e, st, genomes, eps, maze, ln, plastic):
    """Start episode e in `lane`: the genome's weights (its plastic rows only with `plastic`, and
    the rest only if the lane held another genome: a step changes nothing else), initial input,
    start cell, tokens."""
    L = LANES
    gi = eps.genome[e]
    g = genomes[gi]
    if plastic:
        for q in range(SNAP - N_IN):
            st[(GENOME0 + q) * L + lane] = g[q]
    if ln.gen[lane] != gi:
        for q in range(SNAP - N_IN, GENOME_LEN):
            st[(GENOME0 + q) * L + lane] = g[q]
        ln.gen[lane] = gi
    for j in range(N_IN):
        st[(X0 + j) * L + lane] = eps.x0[e, j]
    ln.pos_r[lane] = maze.start_r
    ln.pos_c[lane] = maze.start_c
    ln.steps[lane] = 0
    ln.crashes[lane] = 0
    ln.refused[lane] = 0
    ln.seen[lane] = 0
    ln.episode[lane] = e
    ln.trunk[lane] = -1
    ln.kid_a[lane] = 0
    ln.kid_b[lane] = 0
    ln.ntok[lane] = _place_tokens(eps.left[e], eps.right[e], maze, ln.tok_r, ln.tok_c, ln.tok_t, lane)


@njit(inline="always")
def _token_rows(left, right, maze):
    """(top row, bottom row) of an episode's token cells; (1, 0) when it has none."""
    lo = 1 << 40
    hi = -1
    for t in range(2):
        p = left if t == 0 else right
        if p > 0:
            for k in range(maze.tok_cnt[t]):
                r = maze.anchor_r + p - 1 + maze.tok_off[t, k, 0]
                lo = min(lo, r)
                hi = max(hi, r)
    return (1, 0) if hi < 0 else (lo, hi)


@njit(inline="always")
def _tok_in_view(p, t, r, c, maze):
    """Whether a cell of token t (0 L, 1 R) at Position p > 0 is in the window around (r, c)."""
    for k in range(maze.tok_cnt[t]):
        dr = maze.anchor_r + p - 1 + maze.tok_off[t, k, 0] - r
        dc = maze.anchor_c + maze.tok_off[t, k, 1] - c
        if -1 <= dr <= 1 and -1 <= dc <= 1:
            return True
    return False


@njit(inline="always")
def _view(e, r, c, eps, maze):
    """Which of episode e's tokens are in the window around (r, c): 1 L, 2 R, 3 both."""
    v = 0
    if eps.left[e] > 0 and _tok_in_view(eps.left[e], 0, r, c, maze):
        v = 1
    if eps.right[e] > 0 and _tok_in_view(eps.right[e], 1, r, c, maze):
        v |= 2
    return v


@njit(inline="always")
def _tokens(e, eps):
    """Episode e's tokens: 1 L, 2 R, 3 both."""
    return (1 if eps.left[e] > 0 else 0) | (2 if eps.right[e] > 0 else 0)


@njit(inline="always")
def _add_group(sh, eps, maze, start, end):
    """Episodes start..end-1 (one genome, one initial input) as the next group."""
    k = sh.ctr[_GROUPS]
    sh.start[k] = start
    sh.end[k] = end
    sh.ctr[_GROUPS] = k + 1
    for e in range(start, end):
        sh.lo[e], sh.hi[e] = _token_rows(eps.left[e], eps.right[e], maze)
        sh.branched[e] = PENDING
        sh.kid_a[e] = 0
        sh.kid_b[e] = 0


@njit(inline="always")
def _take(lane, st, genomes, eps, maze, ln, sh):
    """Load the next work into `lane`: a waiting branch first, else the next group (its one
    episode, or its trunk: no tokens, every episode of the group pending).  False if none."""
    L = LANES
    if sh.ctr[_QUEUED] > 0:
        slot = sh.ctr[_HEAD]
        sh.ctr[_HEAD] = (slot + 1) % sh.snap_i.shape[0]
        sh.ctr[_QUEUED] -= 1
        e = sh.snap_i[slot, 0]
        _load(lane, e, st, genomes, eps, maze, ln, False)
        for j in range(N_IN):
            st[(X0 + j) * L + lane] = sh.snap_x[slot, j]
        for q in range(N_SENS * N_IN):
            st[(GENOME0 + q) * L + lane] = sh.snap_x[slot, N_IN + q]
        ln.pos_r[lane] = sh.snap_i[slot, 1]
        ln.pos_c[lane] = sh.snap_i[slot, 2]
        ln.steps[lane] = sh.snap_i[slot, 3]
        ln.crashes[lane] = sh.snap_i[slot, 4]
        ln.refused[lane] = sh.snap_i[slot, 5]
        ln.seen[lane] = sh.snap_i[slot, 6]
        ln.kid_a[lane] = sh.kid_a[e]
        ln.kid_b[lane] = sh.kid_b[e]
        return True
    k = sh.ctr[_NEXT]
    if k >= sh.ctr[_GROUPS]:
        return False
    sh.ctr[_NEXT] = k + 1
    _load(lane, sh.start[k], st, genomes, eps, maze, ln, True)
    size = sh.end[k] - sh.start[k]
    if size > 1:
        ln.ntok[lane] = 0
        ln.trunk[lane] = k
        ln.pend[lane] = size
    return True


@njit(inline="always")
def _queue(e, lane, st, ln, sh):
    """Episode e goes on from lane's state at the start of this step: queued for a lane."""
    L = LANES
    sh.branched[e] = HANDED
    slots = sh.snap_i.shape[0]
    slot = (sh.ctr[_HEAD] + sh.ctr[_QUEUED]) % slots
    sh.ctr[_QUEUED] += 1
    for j in range(N_IN):
        sh.snap_x[slot, j] = st[(X0 + j) * L + lane]
    for q in range(N_SENS * N_IN):
        sh.snap_x[slot, N_IN + q] = st[(GENOME0 + q) * L + lane]
    sh.snap_i[slot, 0] = e
    sh.snap_i[slot, 1] = ln.pos_r[lane]
    sh.snap_i[slot, 2] = ln.pos_c[lane]
    sh.snap_i[slot, 3] = ln.steps[lane]
    sh.snap_i[slot, 4] = ln.crashes[lane]
    sh.snap_i[slot, 5] = ln.refused[lane]
    sh.snap_i[slot, 6] = ln.seen[lane]


@njit(inline="always")
def _branch_off(lane, st, eps, maze, ln, sh):
    """A trunk at the start of a step: each of its pending episodes with a token now in the
    window branches off (the trunk's state queued with it), except a two-token episode of which
    only one token is in view and whose group has that token's one-token episode branching now:
    it becomes that episode's kid.  Returns the episodes still pending."""
    k = ln.trunk[lane]
    r = ln.pos_r[lane]
    c = ln.pos_c[lane]
    m = 0
    for e in range(sh.start[k], sh.end[k]):
        if sh.branched[e] != PENDING or sh.hi[e] < r - 1 or sh.lo[e] > r + 1:
            continue
        v = _view(e, r, c, eps, maze)
        if v:
            sh.now[m] = e
            sh.vin[e] = v
            m += 1
    if m == 0:
        return ln.pend[lane]
    ln.pend[lane] -= m
    for i in range(m):  # the episodes whose every token is in view, each with its kids
        f = sh.now[i]
        tf = _tokens(f, eps)
        if sh.vin[f] != tf:
            continue
        sh.kid_a[f] = sh.ctr[_KIDS]
        if tf != 3:  # a one-token episode: its kids see that same token, and only it, now
            for j in range(m):
                e = sh.now[j]
                v = sh.vin[e]
                if sh.branched[e] != PENDING or v != tf or _tokens(e, eps) != 3 or \
                        (v == 1 and eps.left[e] != eps.left[f]) or (v == 2 and eps.right[e] != eps.right[f]):
                    continue
                sh.branched[e] = KID
                sh.xt[e] = 1 if v == 1 else 0
                sh.xp[e] = eps.right[e] if v == 1 else eps.left[e]
                sh.xlo[e], sh.xhi[e] = _token_rows(sh.xp[e] if v == 2 else 0, sh.xp[e] if v == 1 else 0, maze)
                sh.kid_ord[sh.ctr[_KIDS]] = e
                sh.ctr[_KIDS] += 1
        sh.kid_b[f] = sh.ctr[_KIDS]
        _queue(f, lane, st, ln, sh)
    for i in range(m):  # the rest: no one-token episode to follow
        e = sh.now[i]
        if sh.branched[e] == PENDING:
            _queue(e, lane, st, ln, sh)
    return ln.pend[lane]


@njit(inline="always")
def _kids_off(lane, st, maze, ln, sh):
    """A parent at the start of a step: each of its kids whose second token is now in the window
    goes on from the parent's state."""
    r = ln.pos_r[lane]
    c = ln.pos_c[lane]
    for q in range(ln.kid_a[lane], ln.kid_b[lane]):
        e = sh.kid_ord[q]
        if sh.branched[e] != KID or sh.xhi[e] < r - 1 or sh.xlo[e] > r + 1:
            continue
        if _tok_in_view(sh.xp[e], sh.xt[e], r, c, maze):
            _queue(e, lane, st, ln, sh)
    while ln.kid_a[lane] < ln.kid_b[lane] and sh.branched[sh.kid_ord[ln.kid_a[lane]]] != KID:
        ln.kid_a[lane] += 1


@njit(inline="always")
def _sense(n, st, wallcode, pos_r, pos_c, code, seen, ntok, tok_r, tok_c, tok_t):
    """Step 1 for lanes 0..n-1: the sensor code at the current cell; tokens in the window are
    perceived."""
    for lane in range(n):
        cd, sn = _sensor_code(pos_r[lane], pos_c[lane], wallcode, tok_r, tok_c, tok_t, ntok[lane], lane)
        code[lane] = cd
        seen[lane] |= sn
        st[CODE0 * LANES + lane] = float(cd)


@njit(inline="always")
def _move(m, code, r, c):
    """Step 6: (row, column, crashes) after motor output m from cell (r, c) whose sensor code is
    `code`; a move into an occupied cell is a crash (and no move)."""
    if (code >> (1 + 2 * m)) & 1:  # sensors 1, 3, 5: cells ahead, left, right
        return r, c, 1
    if m == 0:
        return r - 1, c, 0
    if m == 1:
        return r, c - 1, 0
    return r, c + 1, 0


@njit(inline="always")
def _record(trace, t, st, r, c):
    """The motor outputs of step t of lane 0 and the cell (r, c) after it (a traced run has one lane)."""
    for q in range(3):
        trace.motor[t, q] = st[(O0 + q) * LANES]
    trace.pos[t + 1, 0] = r
    trace.pos[t + 1, 1] = c


@njit(inline="always")
def _finish(out, e, judg, steps, crashes, seen):
    """The outcome of episode e."""
    out.judgment[e] = judg
    out.steps[e] = steps
    out.crashes[e] = crashes
    out.perceived[e] = seen


@njit(inline="always")
def _score(e, judg, seen, crashes, eps, gate, scores, left_todo, arrived, first3, n_ep):
    """Population mode: the ended episode's trial score added to its genome's (and its arrival,
    for the gate); after a genome's last task-1 or task-2 trial, its task-3 episodes appended if
    it passes the gate.  Returns the episodes to run."""
    k12 = gate.k1 + gate.k2
    if e >= first3:
        if k12 > 0:
            scores[eps.genome[e], 2] += trial_score(3, judg, seen, crashes, gate.points)
        return n_ep
    g = e // k12
    task = 1 if e % k12 < gate.k1 else 2
    scores[g, task - 1] += trial_score(task, judg, seen, crashes, gate.points)
    if task == 1 and judg == LEFT:
        arrived[g] |= ARRIVED_1
    elif task == 2 and judg == RIGHT:
        arrived[g] |= ARRIVED_2
    left_todo[g] -= 1
    if left_todo[g] == 0 and gate_open(gate.rule, scores[g, 0], scores[g, 1], arrived[g]):
        for k in range(gate.left3.shape[1]):
            eps.genome[n_ep] = g
            eps.left[n_ep] = gate.left3[g, k]
            eps.right[n_ep] = gate.right3[g, k]
            for j in range(N_IN):
                eps.x0[n_ep, j] = eps.x0[e, j]
            n_ep += 1
    return n_ep


@njit(_nrt=False)
def _fill_hole(lane, last, st, ln):
    """Lane `last` (not moved yet this step) moves into the idle `lane`."""
    L = LANES
    for q in range(ROWS):
        st[q * L + lane] = st[q * L + last]
    for q in range(ln.tok_r.shape[0]):
        ln.tok_r[q, lane] = ln.tok_r[q, last]
        ln.tok_c[q, lane] = ln.tok_c[q, last]
        ln.tok_t[q, lane] = ln.tok_t[q, last]
    for a in (ln.pos_r, ln.pos_c, ln.steps, ln.crashes, ln.refused, ln.seen, ln.code, ln.episode, ln.ntok, ln.trunk,
              ln.pend, ln.kid_a, ln.kid_b, ln.gen):
        a[lane] = a[last]


@njit(inline="always")
def _end(lane, judg, n_ep, first3, share, eps, maze, gate, out, scores, left_todo, arrived, ln, sh):
    """Lane's episode has ended with judgment `judg`: its outcome, and those of its kids that never
    saw their second token (or, for a trunk, of its episodes that never saw a token), recorded
    and scored; task-3 groups the gate opens appended.  Returns (episodes, their agent-steps)."""
    k = ln.trunk[lane]
    first_q = ln.kid_a[lane] - 1 if k < 0 else sh.start[k]
    last_q = ln.kid_b[lane] if k < 0 else sh.end[k]
    sn = ln.seen[lane] if k < 0 else 0
    ended = 0
    for q in range(first_q, last_q):
        if k >= 0:
            e = q
            if sh.branched[e] != PENDING:
                continue
        elif q < ln.kid_a[lane]:
            e = ln.episode[lane]
        else:
            e = sh.kid_ord[q]
            if sh.branched[e] != KID:
                continue
        _finish(out, e, judg, ln.steps[lane], ln.crashes[lane], sn)
        ended += ln.steps[lane]
        appended = _score(e, judg, sn, ln.crashes[lane], eps, gate, scores, left_todo, arrived, first3, n_ep)
        if appended > n_ep:
            if share:
                _add_group(sh, eps, maze, n_ep, appended)
            else:
                for q2 in range(n_ep, appended):
                    _add_group(sh, eps, maze, q2, q2 + 1)
            n_ep = appended
    return n_ep, ended


class Work(NamedTuple):
    """The groups and scratch arrays of one call of `_run`, made by `_workspace` (the compiled
    core allocates nothing)."""

    cuts: np.ndarray  # group k of the given episodes is cuts[k]..cuts[k+1]-1
    st: np.ndarray  # the lanes' flat network state (codegen.py), on a cache line
    ln: Lanes
    sh: Share
    left_todo: np.ndarray  # population mode: each genome's task-1 and task-2 trials still running
    arrived: np.ndarray  # ARRIVED_1 | ARRIVED_2 of each genome


def _workspace(eps: Episodes, n_ep: int, maze: MazeArrays, gate: Gate, share: bool) -> Work:
    """Groups and scratch for `_run` on episodes 0..n_ep-1 of `eps` (and the task-3 episodes a
    gate may add).  A group is a run of consecutive episodes of one genome and one initial
    input (each episode alone without `share`).  The queue of branches has room for LANES times
    the biggest group: a new group starts only when the queue is empty, so at most LANES groups
    have episodes waiting, each once."""
    L = LANES
    k12 = gate.k1 + gate.k2
    n_gen = 0 if k12 == 0 else n_ep // k12
    cap = eps.genome.shape[0]
    gi, x0 = eps.genome[:n_ep], eps.x0[:n_ep]
    new = (gi[1:] != gi[:-1]) | (x0[1:] != x0[:-1]).any(axis=1) if share else np.ones(max(n_ep - 1, 0), bool)
    cuts = np.concatenate([[0], np.flatnonzero(new) + 1, [n_ep]]).astype(np.int64) if n_ep else np.zeros(1, np.int64)
    biggest = max(gate.left3.shape[1] if k12 > 0 else 1, int(np.diff(cuts).max(initial=1)))
    slots = L * biggest if share else 1
    ntok_max = 2 * maze.tok_off.shape[1]
    z = np.zeros
    ln = Lanes(*(z(L, np.int64) for _ in range(9)), *(z((ntok_max, L), np.int64) for _ in range(3)),
               np.full(L, -1, np.int64), *(z(L, np.int64) for _ in range(3)), np.full(L, -1, np.int64))
    sh = Share(z(cap + 1, np.int64), z(cap + 1, np.int64), z(cap, np.int64), z(cap, np.int64), z(cap, np.int8),
               z((slots, SNAP)), z((slots, 7), np.int64), z(5, np.int64), *(z(cap, np.int64) for _ in range(8)),
               z(cap, np.int8))
    return Work(cuts, _zeros_aligned(ROWS * L), ln, sh, np.full(n_gen, k12, dtype=np.int64), z(n_gen, np.int64))


@njit(cache=True, error_model="numpy", nogil=True, _nrt=False)  # nogil: a worker's other thread keeps watch
def _run(genomes, eps, n_ep, maze, net, out, gate, scores, trace, share, work):
    """Run episodes 0..n_ep-1 (and, with a gate, the task-3 episodes it appends).  With `share`,
    consecutive episodes of one genome and one initial input run their shared prefix once: their
    trunk (the episode without tokens) runs until each one's token first enters the window, and
    the episode goes on from a copy of the trunk's state there (or takes the trunk's outcome, its
    token never seen); a two-token episode whose first token in view is another episode's one
    token goes on from that episode's state when its second token enters the window.  Returns
    (agent-steps of the episodes, episodes run, agent-steps simulated)."""
    if n_ep == 0:
        return 0, 0, 0
    L = LANES
    k12 = gate.k1 + gate.k2
    n_gen = 0 if k12 == 0 else n_ep // k12  # genomes whose task-3 trials may be appended
    first3 = n_gen * k12  # episodes from here on are task 3
    left_todo, arrived = work.left_todo, work.arrived
    record = trace.pos.shape[0] > 0  # one episode, recorded step by step
    st, ln, sh = work.st, work.ln, work.sh
    pos_r, pos_c, steps, crashes, refused, seen, code = ln.pos_r, ln.pos_c, ln.steps, ln.crashes, ln.refused, \
        ln.seen, ln.code
    # the groups (`_workspace`); a genome's task-3 episodes, appended through the gate, are one more
    for k in range(work.cuts.shape[0] - 1):
        _add_group(sh, eps, maze, work.cuts[k], work.cuts[k + 1])
    total_steps = 0  # lane-steps simulated
    episode_steps = 0  # the episodes' own steps
    n = 0  # live lanes are 0..n-1
    while True:
        # fill idle lanes; a trunk whose tokens come into view hands those episodes on, and a
        # trunk with none pending frees its lane
        lane = 0
        while True:
            if lane == n:
                if n < L and _take(lane, st, genomes, eps, maze, ln, sh):
                    n += 1
                else:
                    break
            if ln.trunk[lane] >= 0 and _branch_off(lane, st, eps, maze, ln, sh) == 0:
                if _take(lane, st, genomes, eps, maze, ln, sh):
                    continue
                n -= 1
                if lane < n:
                    _fill_hole(lane, n, st, ln)
                continue
            if ln.kid_a[lane] < ln.kid_b[lane]:
                _kids_off(lane, st, maze, ln, sh)
            lane += 1
        if n == 0:
            break
        if record and steps[0] == 0:
            trace.pos[0, 0] = pos_r[0]
            trace.pos[0, 1] = pos_c[0]
        _sense(n, st, maze.wallcode, pos_r, pos_c, code, seen, ln.ntok, ln.tok_r, ln.tok_c, ln.tok_t)
        # 2-5, 7: the network, all lanes at once
        # live lanes are packed: the idle tail is skipped in whole vectors (a partial vector would
        # run scalar); idle lanes compute on stale state that _take overwrites before any use
        lanes_step(st, (n + VEC - 1) // VEC, net.beta, net.mu)
        total_steps += n
        # 6, 8: move, end of episode
        lane = 0
        while lane < n:
            m = _motor(st[O0 * L + lane], st[(O0 + 1) * L + lane], st[(O0 + 2) * L + lane])
            pos_r[lane], pos_c[lane], crash = _move(m, code[lane], pos_r[lane], pos_c[lane])
            crashes[lane] += counted_crash(crash, refused[lane], net.per_contact)
            refused[lane] = crash
            if record:
                _record(trace, steps[0], st, pos_r[0], pos_c[0])
            steps[lane] += 1
            judg = maze.endmap[pos_r[lane], pos_c[lane]]
            if judg == NONE and steps[lane] < net.t_max:
                lane += 1
                continue
            n_ep, ended = _end(lane, judg, n_ep, first3, share, eps, maze, gate, out, scores, left_todo, arrived, ln,
                               sh)
            episode_steps += ended
            if _take(lane, st, genomes, eps, maze, ln, sh):
                lane += 1
                continue
            n -= 1
            if lane < n:
                _fill_hole(lane, n, st, ln)
    return episode_steps, n_ep, total_steps
