"""The compiled batch kernel: many episodes at once, exactly the episodes of spec section 4.

`LANES` episodes run side by side in one flat state array (`common/codegen.py` documents the
row layout), lane innermost, so that the generated network step (`common/_step.py`) runs as
SIMD arithmetic over lanes.  Each lane holds its own copy of its genome (plastic rows
included), so one batch mixes genomes, tasks and initial inputs.  A lane whose episode ends
takes the next waiting episode; when none is left, the last live lane moves into the hole so
live lanes stay packed (idle lanes keep computing, harmlessly, until the batch is done).

Arithmetic follows the spec's reference order (bias first, then products in order j = 0,
1, ...; no fused multiply-add).  The one difference from the reference is exp
(`common/fastexp.py`), within about one unit in the last place.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ._step import CODE0, GENOME0, O0, ROWS, X0, lanes_step
from .fastexp import sigmoid
from .lanes import LANES

GENOME_LEN = 360
JUDGE_NONE, JUDGE_LEFT, JUDGE_RIGHT = 0, 1, 2
JUDGMENTS = ("none", "left", "right")


@njit(inline="always")
def _sensor_code(r, c, wallcode, tok_r, tok_c, tok_t, ntok, lane):
    """9-bit occupancy code of the window around (r, c), and perceived flags (bit 0 L, 1 R)."""
    code = wallcode[r, c]
    seen = 0
    for m in range(ntok):
        dr = tok_r[m, lane] - r
        dc = tok_c[m, lane] - c
        if -1 <= dr <= 1 and -1 <= dc <= 1:
            code |= 1 << (3 * (dr + 1) + (dc + 1))
            seen |= 1 << tok_t[m, lane]
    return code, seen


@njit(inline="always")
def _place_tokens(left, right, tok_off, tok_cnt, anchor_r, anchor_c, tok_r, tok_c, tok_t, lane):
    """Token cells of one episode into column `lane`; returns their number."""
    m = 0
    for t in range(2):
        p = left if t == 0 else right
        if p > 0:
            for k in range(tok_cnt[t]):
                tok_r[m, lane] = anchor_r + p - 1 + tok_off[t, k, 0]
                tok_c[m, lane] = anchor_c + tok_off[t, k, 1]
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


@njit(cache=True, error_model="numpy")
def run_batch(genomes, ep_genome, ep_left, ep_right, ep_x0, n_ep,
              wallcode, endmap, start_r, start_c, tok_off, tok_cnt, anchor_r, anchor_c,
              t_max, beta, mu,
              out_judgment, out_steps, out_crashes, out_perceived,
              gate_k1, gate_k2, gate_left, gate_right, points):
    """Run episodes 0..n_ep-1: episode e uses genome genomes[ep_genome[e]], token L at
    Position ep_left[e] (0 = absent), token R at ep_right[e], initial input ep_x0[e].  Writes
    per episode the judgment (0 none, 1 left, 2 right), steps, crashes and perceived flags
    (bit 0 L, bit 1 R).

    With gate_k1 + gate_k2 > 0 (population mode), episodes g*(k1+k2) .. are genome g's
    k1 task-1 then k2 task-2 trials; as soon as a genome has finished them with both task
    scores > 0 (points = perceive, goal, crash), its task-3 trials (gate_left[k],
    gate_right[k]) are appended to the episode arrays and run in the same batch, so the batch
    has one tail, not two.  Returns (agent-steps simulated, episodes run)."""
    if n_ep == 0:
        return 0, 0
    k12 = gate_k1 + gate_k2
    n_gen = 0 if k12 == 0 else n_ep // k12  # genomes whose task-3 trials may be appended
    left_todo = np.full(n_gen, k12, dtype=np.int64)
    score1 = np.zeros(n_gen, dtype=np.int64)
    score2 = np.zeros(n_gen, dtype=np.int64)
    L = LANES
    st = np.zeros(ROWS * L)
    ntok_max = 2 * tok_off.shape[1]
    pos_r = np.zeros(L, dtype=np.int64)
    pos_c = np.zeros(L, dtype=np.int64)
    steps = np.zeros(L, dtype=np.int64)
    crashes = np.zeros(L, dtype=np.int64)
    seen = np.zeros(L, dtype=np.int64)
    code = np.zeros(L, dtype=np.int64)
    episode = np.zeros(L, dtype=np.int64)
    ntok = np.zeros(L, dtype=np.int64)
    tok_r = np.zeros((ntok_max, L), dtype=np.int64)
    tok_c = np.zeros((ntok_max, L), dtype=np.int64)
    tok_t = np.zeros((ntok_max, L), dtype=np.int64)
    total_steps = 0
    next_ep = 0
    n = 0  # live lanes are 0..n-1
    while True:
        # fill idle lanes (at the start, and when task-3 trials were added after lanes idled)
        while n < L and next_ep < n_ep:
            _load(n, next_ep, st, genomes, ep_genome, ep_left, ep_right, ep_x0, start_r, start_c,
                  tok_off, tok_cnt, anchor_r, anchor_c, pos_r, pos_c, steps, crashes, seen,
                  episode, ntok, tok_r, tok_c, tok_t)
            n += 1
            next_ep += 1
        if n == 0:
            break
        # 1. sensors at the current cell; tokens in the window are perceived
        for lane in range(n):
            cd, sn = _sensor_code(pos_r[lane], pos_c[lane], wallcode, tok_r, tok_c, tok_t,
                                  ntok[lane], lane)
            code[lane] = cd
            seen[lane] |= sn
            st[CODE0 * L + lane] = float(cd)
        # 2-5, 7: the network, all lanes at once
        lanes_step(st, (n + 3) & ~3, beta, mu)  # live lanes are packed: skip the idle tail
        total_steps += n
        # 6, 8: move (a move into an occupied cell is a crash), end of episode
        lane = 0
        while lane < n:
            m = _motor(st[O0 * L + lane], st[(O0 + 1) * L + lane], st[(O0 + 2) * L + lane])
            if (code[lane] >> (1 + 2 * m)) & 1:  # sensors 1, 3, 5: cells ahead, left, right
                crashes[lane] += 1
            elif m == 0:
                pos_r[lane] -= 1
            elif m == 1:
                pos_c[lane] -= 1
            else:
                pos_c[lane] += 1
            steps[lane] += 1
            judg = endmap[pos_r[lane], pos_c[lane]]
            if judg == 0 and steps[lane] < t_max:
                lane += 1
                continue
            e = episode[lane]
            out_judgment[e] = judg
            out_steps[e] = steps[lane]
            out_crashes[e] = crashes[lane]
            out_perceived[e] = seen[lane]
            if k12 > 0 and e < n_gen * k12:
                g = e // k12
                task1 = e % k12 < gate_k1
                need = 1 if task1 else 2
                sc = points[2] * crashes[lane]
                if seen[lane] & need:
                    sc += points[0]
                if judg == need:  # task 1: left (1), task 2: right (2)
                    sc += points[1]
                if task1:
                    score1[g] += sc
                else:
                    score2[g] += sc
                left_todo[g] -= 1
                if left_todo[g] == 0 and score1[g] > 0 and score2[g] > 0:
                    for k in range(gate_left.shape[0]):
                        ep_genome[n_ep] = ep_genome[e]
                        ep_left[n_ep] = gate_left[k]
                        ep_right[n_ep] = gate_right[k]
                        for j in range(12):
                            ep_x0[n_ep, j] = ep_x0[e, j]
                        n_ep += 1
            if next_ep < n_ep:
                _load(lane, next_ep, st, genomes, ep_genome, ep_left, ep_right, ep_x0, start_r,
                      start_c, tok_off, tok_cnt, anchor_r, anchor_c, pos_r, pos_c, steps,
                      crashes, seen, episode, ntok, tok_r, tok_c, tok_t)
                next_ep += 1
                lane += 1
                continue
            n -= 1
            if lane < n:
                # the last live lane moves into this hole; it has not moved yet this step
                for q in range(ROWS):
                    st[q * L + lane] = st[q * L + n]
                for q in range(ntok_max):
                    tok_r[q, lane] = tok_r[q, n]
                    tok_c[q, lane] = tok_c[q, n]
                    tok_t[q, lane] = tok_t[q, n]
                pos_r[lane] = pos_r[n]
                pos_c[lane] = pos_c[n]
                steps[lane] = steps[n]
                crashes[lane] = crashes[n]
                seen[lane] = seen[n]
                code[lane] = code[n]
                episode[lane] = episode[n]
                ntok[lane] = ntok[n]
    return total_steps, n_ep


@njit(inline="always")
def _load(lane, e, st, genomes, ep_genome, ep_left, ep_right, ep_x0, start_r, start_c,
          tok_off, tok_cnt, anchor_r, anchor_c, pos_r, pos_c, steps, crashes, seen, episode,
          ntok, tok_r, tok_c, tok_t):
    """Start episode e in `lane`: fresh genome weights, initial input, start cell, tokens."""
    L = LANES
    g = genomes[ep_genome[e]]
    for q in range(GENOME_LEN):
        st[(GENOME0 + q) * L + lane] = g[q]
    for j in range(12):
        st[(X0 + j) * L + lane] = ep_x0[e, j]
    pos_r[lane] = start_r
    pos_c[lane] = start_c
    steps[lane] = 0
    crashes[lane] = 0
    seen[lane] = 0
    episode[lane] = e
    ntok[lane] = _place_tokens(ep_left[e], ep_right[e], tok_off, tok_cnt, anchor_r, anchor_c,
                               tok_r, tok_c, tok_t, lane)


@njit(cache=True, error_model="numpy")
def run_traced(genome, left, right, x0, wallcode, endmap, start_r, start_c, tok_off, tok_cnt,
               anchor_r, anchor_c, t_max, beta, mu, out_pos, out_motor):
    """One episode, scalar, recording positions (t_max + 1, 2) and motor outputs (t_max, 3).
    Same arithmetic as `run_batch`.  Returns (judgment, steps, crashes, perceived)."""
    W1 = genome[0:144].copy().reshape(12, 12)
    b1 = genome[144:156]
    W2 = genome[156:336].reshape(15, 12)
    b2 = genome[336:351]
    eta = genome[351:360]
    x = x0.copy()
    h = np.empty(12)
    hp = np.empty(12)
    o = np.empty(15)
    s = np.empty(9)
    ntok_max = 2 * tok_off.shape[1]
    tok_r = np.zeros((ntok_max, 1), dtype=np.int64)
    tok_c = np.zeros((ntok_max, 1), dtype=np.int64)
    tok_t = np.zeros((ntok_max, 1), dtype=np.int64)
    ntok = _place_tokens(left, right, tok_off, tok_cnt, anchor_r, anchor_c, tok_r, tok_c, tok_t, 0)
    r, c = start_r, start_c
    out_pos[0, 0] = r
    out_pos[0, 1] = c
    crashes = 0
    seen = 0
    judg = 0
    steps = 0
    omm = 1.0 - mu
    while steps < t_max:
        cd, sn = _sensor_code(r, c, wallcode, tok_r, tok_c, tok_t, ntok, 0)
        seen |= sn
        for k in range(9):
            s[k] = float((cd >> k) & 1)
        for i in range(12):
            a = b1[i]
            for j in range(12):
                a += W1[i, j] * x[j]
            h[i] = sigmoid(a, beta)
        for k in range(12):
            hp[k] = omm * s[k] + mu * h[k] if k < 9 else h[k]
        for i in range(15):
            a = b2[i]
            for j in range(12):
                a += W2[i, j] * hp[j]
            o[i] = sigmoid(a, beta)
        for i in range(9):
            e = eta[i] * (s[i] - h[i])
            for j in range(12):
                W1[i, j] += e * x[j]
        m = _motor(o[0], o[1], o[2])
        if (cd >> (1 + 2 * m)) & 1:
            crashes += 1
        elif m == 0:
            r -= 1
        elif m == 1:
            c -= 1
        else:
            c += 1
        for j in range(12):
            x[j] = o[3 + j]
        out_motor[steps, 0] = o[0]
        out_motor[steps, 1] = o[1]
        out_motor[steps, 2] = o[2]
        steps += 1
        out_pos[steps, 0] = r
        out_pos[steps, 1] = c
        judg = endmap[r, c]
        if judg != 0:
            break
    return judg, steps, crashes, seen
