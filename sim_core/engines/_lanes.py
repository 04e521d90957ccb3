"""Lockstep kernel of the fast engine: L conditions of one candidate in one loop.

A robust trial flies the same gains along the same reference under K conditions (plants,
noise draws, currents). At a given step their Riccati equations differ only through each
condition's measured state, so one Schur form, of the conditions' mean closed loop, serves
the chord iterations of all of them, and each iteration's Lyapunov solves run for every
condition at once with the condition (lane) index innermost, where the compiler vectorizes
across lanes. Measured before writing this (``benchmarks/engine_speed.py``'s conditions
section has the figures): a shared form of the mean closed loop needs about 8 % more chord
iterations than each condition's own stale form, one lane's form 35 % more.

Everything else of a step (the model, the control law, delay, saturation, lag and rate
limit, RK4 on each condition's own plant) is the scalar kernel's (``_kernels``), lane by
lane. A lane that cannot be solved by the shared chord within ``max_iter`` iterations is
handed back to Python for a full solve, the others keep their step's solution.

Arrays of the lanes: ``P``, ``P_prev``, ``P_prev2`` (12, 12, L); ``x`` (L, n + 1, 12); ``tau``
and ``tau_cmd`` (L, n + 1, 6); ``meas`` (L, n + 1, 12) or (L, 1, 12) without noise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from sim_core.engines import _kernels as K  # noqa: N812  (as in sim_core.engines.fast)
from sim_core.engines._command import EULER, ok_pitch
from sim_core.engines._kernels import I64, U8, F
from sim_core.engines._stages import (
    actuate,
    check,
    control,
    deliver,
    estimate,
    plant,
    sdc,
    sense,
)

#: Lane state codes (``done``): running, or one of the scalar kernel's exit codes, or
#: too stiff (more hard steps, full solves or Newton steps of the lane's own, than allowed).
RUNNING = -1
TOO_STIFF = 6
#: ``run_lanes``' answer when ``halt`` is set and a lane has ended early: the caller stops.
HALTED = 7

#: Per-lane statistics (``stats`` rows, columns as the scalar kernel's ``S_*``).
N_STATS = K.N_STATS

#: Lanes of one group: two widths, each a compile-time constant so that every loop over the
#: lanes has a known trip count (unrolled and vectorized). The width reaches the kernels as
#: the type of ``LaneWorkRec.width``, a tuple of that many zeros (a tuple's length is part of
#: its type, so ``len(width)`` is a constant and each width compiles its own kernels). Fewer
#: conditions than a group's width are padded with ended lanes.
#: Why two (measured, ``docs/results/speed.md``, "Two widths of lanes"): a group of 16 flies
#: K = 16 conditions in 0.86 of the time two groups of 8 take (one shared Schur form where
#: there were two), but a group of 8 flies K <= 8 in 0.74 of a padded group of 16's.
NARROW = 8
WIDE = 16
#: The type of a kernel's ``width`` argument: a tuple of L zeros.
W = tuple[float, ...]


def group_sizes(n: int, wide: bool = True) -> list[tuple[int, int]]:
    """How ``n`` conditions are flown: (conditions, width) per group, in order.

    Wide groups while more than a narrow group's worth remain, then one narrow group for
    the rest (at most ``NARROW``): K = 12 is one wide group, K = 20 a wide and a narrow.
    ``wide=False``: narrow groups only (a pruned robust trial stops at a group's end, so
    smaller groups waste less on a candidate that is pruned; ``tuner.objective``)."""
    out: list[tuple[int, int]] = []
    left = n
    while left > NARROW:
        take = min(left, WIDE if wide else NARROW)
        out.append((take, WIDE if take > NARROW else NARROW))
        left -= take
    if left > 0:
        out.append((left, NARROW))
    return out


def group_ranges(n: int, wide: bool = True) -> list[tuple[int, int]]:
    """The index ranges [a, b) of ``group_sizes(n, wide)``'s groups. Every group but the
    last is full, so a run of whole groups from these ranges, flown on its own, is split into
    the same groups (``tuner.certify.split`` relies on it)."""
    out: list[tuple[int, int]] = []
    a = 0
    for used, _ in group_sizes(n, wide):
        out.append((a, a + used))
        a += used
    return out


def width_token(lanes: int) -> W:
    """``LaneWorkRec.width`` for a group of ``lanes``."""
    return (0.0,) * lanes


class LaneWorkspace:
    """Scratch arrays of the lockstep kernel for L lanes (allocated once per group)."""

    def __init__(self, lanes: int = NARROW) -> None:
        f = np.zeros
        n = K.N
        self.lanes = lanes
        self.m = f((8, n, n, lanes))  # lane matrices, see the LM_* indices
        self.g6 = f((3, 6, 6, lanes))  # A_eta, B_v and G of every lane
        self.v = f((7, lanes))  # lane vectors, see the LV_* indices
        self.s = f(4 * lanes + FAC * MAX_BLOCKS)  # Sylvester: right-hand sides, factors
        self.scalar = K.Workspace()  # the scalar kernel's scratch for the lane-by-lane parts
        self.flags = np.zeros((5, lanes), dtype=np.uint8)  # see the LF_* indices


# Indices into LaneWorkspace.m
LM_RES, LM_X, LM_C, LM_Z, LM_PE, LM_PA, LM_T1, LM_R2 = range(8)
# Indices into LaneWorkspace.v
# (LV_ACC: the first of the residual's 3 rows of per-lane sums)
LV_R0, LV_R1, LV_RES, LV_NEW, LV_ACC = range(5)
# Indices into LaneWorkspace.flags
LF_ACT, LF_CONV, LF_UNDO, LF_BEST, LF_OWN = range(5)


@njit(cache=True)
def residual_lanes(
    width: W, P3: F, Aeta3: F, G3: F, qd: F, RES3: F, PA3: F, PE3: F, acc: F, out: F
) -> None:
    """``_kernels.residual`` for every lane at once: RES and the relative residual ``out``.

    The same measure from the same structure (A and E act among the rates only), written
    for the lanes: P A and P E are kept at their rate columns only (``PA[r, j]`` is
    (P A)[r, 2 j + 1]), and P E P, RES and their norms are computed on one triangle (all
    three are symmetric). Flat indices with the lane innermost, and each sum over m inside
    the loop over the lanes (unrolled, so the lanes' sums stay in registers): measured 3.7
    us for 8 lanes against 4.9 us with 3-D indexing and the sums in memory. ``acc`` (3, L)
    is scratch.
    """
    n = 12
    L = len(width)
    NL = n * L
    P = P3.ravel()
    Aeta = Aeta3.ravel()
    G = G3.ravel()
    RES = RES3.ravel()
    PA = PA3.ravel()
    PE = PE3.ravel()
    for r in range(n):
        for j in range(6):
            for lane in range(L):
                sa = P[r * NL + 2 * j * L + lane]
                se = 0.0
                for m in range(6):
                    prv = P[r * NL + (2 * m + 1) * L + lane]
                    sa += prv * Aeta[(m * 6 + j) * L + lane]
                    se += prv * G[(m * 6 + j) * L + lane]
                PA[r * NL + j * L + lane] = sa
                PE[r * NL + j * L + lane] = se
    res, npa, npep = acc[0], acc[1], acc[2]
    for lane in range(L):
        res[lane] = 0.0
        npa[lane] = 0.0
        npep[lane] = 0.0
    nq = 0.0
    for r in range(n):
        for lane in range(L):
            s = 0.0
            for j in range(6):
                v = PA[r * NL + j * L + lane]
                s += v * v
            npa[lane] += s
    for r in range(n):
        for c in range(r, n):
            q = qd[r] if r == c else 0.0
            w = 1.0 if r == c else 2.0  # an off-diagonal entry stands for two
            nq += q * q
            odd_c = c % 2 == 1
            odd_r = r % 2 == 1
            for lane in range(L):
                pep = 0.0
                for m in range(6):
                    pep += PE[r * NL + m * L + lane] * P[(2 * m + 1) * NL + c * L + lane]
                a_rc = PA[r * NL + (c // 2) * L + lane] if odd_c else 0.0
                a_cr = PA[c * NL + (r // 2) * L + lane] if odd_r else 0.0
                v = a_rc + a_cr - pep + q
                RES[r * NL + c * L + lane] = v
                RES[c * NL + r * L + lane] = v
                res[lane] += w * v * v
                npep[lane] += w * pep * pep
    for lane in range(L):
        scale = 2.0 * math.sqrt(npa[lane]) + math.sqrt(npep[lane]) + math.sqrt(nq)
        out[lane] = math.sqrt(res[lane]) / max(scale, 1e-300)


#: Entries per block in a factored Sylvester recursion (``sylvester_factor``): r0, c0, p,
#: q, the block matrix's LU factors (16) and pivots (4).
FAC = 24
#: Blocks of the recursion at most (every eigenvalue real: 12 * 13 / 2).
MAX_BLOCKS = 78


@njit(cache=True)
def sylvester_factor(Tf: F, fac: F) -> int:
    """Factor the block systems of ``sylvester_lanes`` for T once; returns the block count,
    or -1 if one is singular.

    The recursion's diagonal-block systems T_kk^T Y + Y T_ll depend on T only, so a Schur
    form's factors serve every iteration until the form is refreshed (about 15 on a noisy
    run): at this size the per-block set-up, not the arithmetic, was the solve's cost.
    """
    n = 12
    nb = 0
    r0 = 0
    while r0 < n:
        p = 2 if r0 + 1 < n and Tf[r0 + 1 + r0 * n] != 0.0 else 1
        c0 = r0
        while c0 < n:
            q = 2 if c0 + 1 < n and Tf[c0 + 1 + c0 * n] != 0.0 else 1
            m = p * q
            f = fac[nb * FAC : (nb + 1) * FAC]
            f[0], f[1], f[2], f[3] = r0, c0, p, q
            S = f[4:20]
            piv = f[20:24]
            for a in range(p):
                for b in range(q):
                    u = a + p * b
                    for v in range(4):
                        S[4 * u + v] = 0.0
                    for a2 in range(p):
                        S[4 * u + a2 + p * b] += Tf[r0 + a2 + (r0 + a) * n]
                    for b2 in range(q):
                        S[4 * u + a + p * b2] += Tf[c0 + b2 + (c0 + b) * n]
            for k in range(m):  # LU with partial pivoting; the multipliers stay below
                big = abs(S[4 * k + k])
                pv = k
                for r in range(k + 1, m):
                    if abs(S[4 * r + k]) > big:
                        big = abs(S[4 * r + k])
                        pv = r
                if big == 0.0:
                    return -1
                piv[k] = pv
                if pv != k:
                    # Columns from k on only: the multipliers left of k stay where step k
                    # used them, as the lanes replay the swaps and eliminations in turn.
                    for v in range(k, m):
                        S[4 * k + v], S[4 * pv + v] = S[4 * pv + v], S[4 * k + v]
                for r in range(k + 1, m):
                    S[4 * r + k] /= S[4 * k + k]
                    for v in range(k + 1, m):
                        S[4 * r + v] -= S[4 * r + k] * S[4 * k + v]
            nb += 1
            c0 += q
        r0 += p
    return nb


@njit(cache=True)
def sylvester_lanes(width: W, Tf: F, fac: F, nb: int, C: F, rhs: F) -> None:
    """``_kernels.sylvester_tt`` with one T and L right-hand sides: T^T Y + Y T = C, in place.

    C is (12, 12, L), symmetric in its first two indices; ``fac`` holds T's ``nb`` factored
    blocks (``sylvester_factor``), in the recursion's order; ``rhs`` (4 L) is scratch.
    """
    n = 12
    L = len(width)
    for bi in range(nb):
        f = fac[bi * FAC : (bi + 1) * FAC]
        r0, c0, p, q = int(f[0]), int(f[1]), int(f[2]), int(f[3])
        m = p * q
        for a in range(p):
            ra = r0 + a
            for b in range(q):
                cb = c0 + b
                o = (a + p * b) * L
                for lane in range(L):
                    rhs[o + lane] = C[ra, cb, lane]
                for k in range(r0):
                    t = Tf[k + ra * n]
                    if t != 0.0:
                        for lane in range(L):
                            rhs[o + lane] -= t * C[k, cb, lane]
                for k in range(c0):
                    t = Tf[k + cb * n]
                    if t != 0.0:
                        for lane in range(L):
                            rhs[o + lane] -= C[ra, k, lane] * t
        for k in range(m):  # the factored elimination on every lane's right-hand side
            pv = int(f[20 + k])
            if pv != k:
                for lane in range(L):
                    tmp = rhs[k * L + lane]
                    rhs[k * L + lane] = rhs[pv * L + lane]
                    rhs[pv * L + lane] = tmp
            for r in range(k + 1, m):
                g = f[4 + 4 * r + k]
                if g != 0.0:
                    for lane in range(L):
                        rhs[r * L + lane] -= g * rhs[k * L + lane]
        for k in range(m - 1, -1, -1):
            for v in range(k + 1, m):
                sv = f[4 + 4 * k + v]
                for lane in range(L):
                    rhs[k * L + lane] -= sv * rhs[v * L + lane]
            d = f[4 + 4 * k + k]
            for lane in range(L):
                rhs[k * L + lane] /= d
        for a in range(p):
            for b in range(q):
                o = (a + p * b) * L
                for lane in range(L):
                    y = rhs[o + lane]
                    C[r0 + a, c0 + b, lane] = y
                    C[c0 + b, r0 + a, lane] = y


@njit(cache=True)
def lyap_lanes(width: W, Tf: F, Uf: F, fac: F, nb: int, W: F, X: F, C: F, Z: F, S: F) -> None:
    """Acl^T X + X Acl = -W for every lane, given the shared Acl's Schur form (Tf, Uf) and
    its factored Sylvester blocks (``fac``, ``nb``).

    The shared U makes each transformation one matrix product over all lanes at once: seen
    as 12 x 12 L, a lane-innermost array is multiplied on the left by U or U^T with BLAS
    (measured: 9.8 us for 8 lanes against 18 us for the loops), and a per-lane transpose
    between two left products gives the right product (W, Y and X are symmetric).
    """
    n = 12
    L = len(width)
    Ut = Uf.reshape(n, n)  # the column-major U read row by row: U^T
    U = Ut.T
    Wf = W.reshape(n, n * L)
    Zf = Z.reshape(n, n * L)
    Cf = C.reshape(n, n * L)
    Xf = X.reshape(n, n * L)
    np.dot(Ut, Wf, Zf)  # Z = U^T W
    for i in range(n):  # X as scratch: X[i, a] = -Z[a, i], lane by lane
        for a in range(n):
            for lane in range(L):
                X[i, a, lane] = -Z[a, i, lane]
    np.dot(Ut, Xf, Cf)  # C = -U^T (U^T W)^T = -U^T W U
    sylvester_lanes(width, Tf, fac, nb, C, S)
    np.dot(U, Cf, Zf)  # Z = U Y
    for i in range(n):
        for a in range(n):
            for lane in range(L):
                C[i, a, lane] = Z[a, i, lane]
    np.dot(U, Cf, Xf)  # X = U (U Y)^T = U Y U^T


@njit(cache=True)
def _mean_closed_loop(width: W, P: F, Aeta: F, G: F, use: U8, Acl: F) -> None:
    """The mean over the lanes in ``use`` of A - E P (the SDC structure: A and E act among
    the rates only, the kinematic rows are the identity from each rate to its position)."""
    n = 12
    L = len(width)
    cnt = 0
    for lane in range(L):
        if use[lane]:
            cnt += 1
    for i in range(n):
        for j in range(n):
            Acl[i, j] = 0.0
    for i in range(6):
        Acl[2 * i, 2 * i + 1] = 1.0
    for lane in range(L):
        if not use[lane]:
            continue
        for i in range(6):
            for c in range(n):
                s = 0.0
                for m in range(6):
                    s += G[i, m, lane] * P[2 * m + 1, c, lane]
                a = Aeta[i, c // 2, lane] if c % 2 == 1 else 0.0
                Acl[2 * i + 1, c] += (a - s) / cnt


@njit(cache=True)
def _warm_start_lanes(
    sol: tuple[F, F, F, I64], hist: int, Aeta: F, G: F, qd: F, extrapolate: bool, act: U8, lws: Any
) -> None:
    """Each active lane's start, as ``_kernels._warm_start``: P or its linear or quadratic
    extrapolation, whichever has the smallest residual (into ``lv[LV_R0]``, the residual
    matrices into ``lm[LM_RES]``); the lanes' histories shift by one."""
    n = 12
    L = len(lws.width)
    P, P_prev, P_prev2, stats = sol
    lm, lv = lws.m, lws.v
    RES, X = lm[LM_RES], lm[LM_X]
    PE, PA, Pe, R2 = lm[LM_PE], lm[LM_PA], lm[LM_T1], lm[LM_R2]
    r0, r1 = lv[LV_R0], lv[LV_R1]
    acc = lv[LV_ACC : LV_ACC + 3]
    best = lws.flags[LF_BEST]
    residual_lanes(lws.width, P, Aeta, G, qd, RES, PA, PE, acc, r0)
    for lane in range(L):
        best[lane] = 0
    if extrapolate:
        for order in range(1, hist + 1):
            for i in range(n):
                for j in range(n):
                    for lane in range(L):
                        if order == 1:
                            Pe[i, j, lane] = 2.0 * P[i, j, lane] - P_prev[i, j, lane]
                        else:
                            Pe[i, j, lane] = (
                                3.0 * (P[i, j, lane] - P_prev[i, j, lane]) + P_prev2[i, j, lane]
                            )
            residual_lanes(lws.width, Pe, Aeta, G, qd, R2, PA, PE, acc, r1)
            for lane in range(L):
                if act[lane] and r1[lane] < r0[lane]:
                    best[lane] = order
                    r0[lane] = r1[lane]
                    for i in range(n):
                        for j in range(n):
                            RES[i, j, lane] = R2[i, j, lane]
                            X[i, j, lane] = Pe[i, j, lane]  # X is free until the iterations
    for lane in range(L):
        if not act[lane]:
            continue
        for i in range(n):
            for j in range(n):
                P_prev2[i, j, lane] = P_prev[i, j, lane]
                P_prev[i, j, lane] = P[i, j, lane]
                if best[lane] > 0:
                    P[i, j, lane] = X[i, j, lane]
        stats[lane, K.S_STEPS] += 1
        if best[lane] > 0:
            stats[lane, K.S_EXTRAPOLATED] += 1


@njit(cache=True, inline="always")
def _zero_lane(RES: F, lane: int) -> None:
    for i in range(12):
        for j in range(12):
            RES[i, j, lane] = 0.0  # a converged lane's correction is exactly zero


@njit(cache=True)
def _chord_lanes(
    sol: tuple[F, F, F, I64],
    Aeta: F,
    G: F,
    qd: F,
    solver: Any,
    lanes: Any,
    left: int,
    lws: Any,
    ws: Any,
) -> int:
    """Chord iterations of the unconverged lanes on the shared Schur form, refactored at the
    mean closed loop of the unconverged lanes whenever a lane contracts by less than
    ``CHORD_RHO`` or the chord is paused; returns the iterations run (``lv[LV_RES]``: each
    lane's residual, ``flags[LF_CONV]``: the converged lanes)."""
    n = 12
    L = len(lws.width)
    P, _, _, stats = sol
    tol, max_iter = solver.tol, solver.max_iter
    cstate, shared = lanes.cstate, lanes.shared
    lm, lv, flags = lws.m, lws.v, lws.flags
    RES, X, C, Z = lm[LM_RES], lm[LM_X], lm[LM_C], lm[LM_Z]
    PE, PA = lm[LM_PE], lm[LM_PA]
    res, rnew = lv[LV_RES], lv[LV_NEW]
    acc = lv[LV_ACC : LV_ACC + 3]
    conv, undo = flags[LF_CONV], flags[LF_UNDO]
    Tf, Uf = ws.cols[K.C_T], ws.cols[K.C_U]
    fac = lws.s[4 * L :]
    refresh = cstate[0] < 0.5 or cstate[1] > 0
    fresh = False  # the form in hand was factored in this step
    it = 0
    while it < max_iter and left > 0:
        it += 1
        if refresh:
            if not _factor_mean(P, Aeta, G, conv, undo, stats, lanes, lws, ws):
                break
            refresh = False
            fresh = True
        shared[1] += 1
        lyap_lanes(lws.width, Tf, Uf, fac, int(cstate[2]), RES, X, C, Z, lws.s)
        for i in range(n):
            for j in range(n):
                for lane in range(L):
                    P[i, j, lane] += X[i, j, lane]
        residual_lanes(lws.width, P, Aeta, G, qd, RES, PA, PE, acc, rnew)
        any_undo = False
        for lane in range(L):
            undo[lane] = 0
            if conv[lane]:
                continue
            stats[lane, K.S_ITERS] += 1
            stats[lane, K.S_CHORD] += 1
            if rnew[lane] > K.CHORD_RHO * res[lane]:
                refresh = True  # factor the current iterates next
                if not fresh:
                    cstate[1] = K.CHORD_PAUSE
            elif rnew[lane] > 0.0 and rnew[lane] < res[lane]:
                # At this rate, would the chord reach the tolerance in the iterations left?
                rate = rnew[lane] / res[lane]
                if rnew[lane] * rate ** (max_iter - it) > tol:
                    refresh = True
            if rnew[lane] > res[lane]:  # the form made it worse: undo this lane's step
                undo[lane] = 1
                any_undo = True
                for i in range(n):
                    for j in range(n):
                        P[i, j, lane] -= X[i, j, lane]
            else:
                res[lane] = rnew[lane]
        if any_undo:
            residual_lanes(lws.width, P, Aeta, G, qd, RES, PA, PE, acc, rnew)
        for lane in range(L):
            if conv[lane]:
                _zero_lane(RES, lane)
                continue
            if undo[lane]:
                res[lane] = rnew[lane]
            if res[lane] <= tol:
                conv[lane] = 1
                left -= 1
                _zero_lane(RES, lane)
    return it


@njit(cache=True, inline="always")
def _factor_mean(
    P: F, Aeta: F, G: F, conv: U8, undo: U8, stats: I64, lanes: Any, lws: Any, ws: Any
) -> bool:
    """Factor the mean closed loop of the unconverged lanes (the shared Schur form and its
    Sylvester blocks); False when it is not stable or cannot be factored."""
    L = len(lws.width)
    cstate = lanes.cstate
    for lane in range(L):
        undo[lane] = 1 - conv[lane]  # (undo as scratch: the lanes of the mean)
    Acl = ws.mats[K.M_ACL]
    Tf, Uf = ws.cols[K.C_T], ws.cols[K.C_U]
    _mean_closed_loop(lws.width, P, Aeta, G, undo, Acl)
    max_re = K.schur(Acl, Tf, Uf, ws.vecs[K.V_WR], ws.vecs[K.V_WI], ws.work, ws.ints, ws.chars)
    lanes.shared[0] += 1
    for lane in range(L):
        if not conv[lane]:
            stats[lane, K.S_SCHUR] += 1
    if not max_re < 0.0:
        cstate[0] = 0.0
        return False
    nb = sylvester_factor(Tf, lws.s[4 * L :])
    if nb < 0:
        cstate[0] = 0.0
        return False
    cstate[0] = 1.0
    cstate[2] = nb
    return True


@njit(cache=True)
def riccati_lanes(
    sol: tuple[F, F, F, I64],
    hist: int,
    Aeta: F,
    G: F,
    qd: F,
    solver: Any,
    lanes: Any,
    act: U8,
    lws: Any,
    ws: Any,
) -> bool:
    """One step's Riccati solve for the lanes in ``act``; True when every one converged.

    ``sol`` is (P, P_prev, P_prev2, stats); ``lanes`` a ``_records.LaneRec``. Warm start
    per lane as the scalar kernel's (``_warm_start_lanes``); then chord iterations of all
    unconverged lanes on the shared Schur form (``_chord_lanes``). Lanes left unconverged
    finish with Newton steps of their own, or get ``need`` set and their P restored to the
    previous step's. ``lanes.cstate``: [a Schur form is in hand, steps the chord stays
    paused, the count of its factored Sylvester blocks]. A lane that finishes with Newton
    steps of its own counts one ``hard`` step; past ``limit`` (unless negative) it gets
    ``need`` 2 instead: too stiff.
    """
    L = len(lws.width)
    stats = sol[3]
    need, cstate = lanes.need, lanes.cstate
    r0, res = lws.v[LV_R0], lws.v[LV_RES]
    conv, own = lws.flags[LF_CONV], lws.flags[LF_OWN]
    _warm_start_lanes(sol, hist, Aeta, G, qd, solver.extrapolate, act, lws)
    if cstate[1] > 0:
        cstate[1] -= 1
    left = 0
    for lane in range(L):
        need[lane] = 0
        own[lane] = 0
        res[lane] = r0[lane]
        conv[lane] = 1 if (not act[lane]) or r0[lane] <= solver.tol else 0
        if act[lane] and conv[lane]:
            stats[lane, K.S_ACCEPT_GUESS] += 1
        if conv[lane]:
            _zero_lane(lws.m[LM_RES], lane)
        else:
            left += 1
    if left == 0:
        return True
    it = _chord_lanes(sol, Aeta, G, qd, solver, lanes, left, lws, ws)
    for lane in range(L):
        if act[lane] and stats[lane, K.S_MAX_ITERS] < it:
            stats[lane, K.S_MAX_ITERS] = it
        if act[lane] and not conv[lane]:
            # The shared iterations ran out or failed: this lane is far from the others (a
            # stiff candidate under this condition) and finishes with Newton steps of its
            # own. (Leaving the shared iterations earlier, at a poor contraction, was
            # measured slower: lanes contract poorly now and then and recover.)
            own[lane] = 1
            lanes.shared[2] += 1
    return _own_newton(sol, Aeta, G, qd, solver, lanes, lws, ws)


@njit(cache=True, inline="always")
def _own_newton(
    sol: tuple[F, F, F, I64], Aeta: F, G: F, qd: F, solver: Any, lanes: Any, lws: Any, ws: Any
) -> bool:
    """The lanes in ``lws.flags[LF_OWN]`` finish with Newton steps of their own
    (``_newton_lane``), are too stiff, or are handed back; True if none is handed back or
    too stiff."""
    P, P_prev, _, stats = sol
    need, hard, limit = lanes.need, lanes.hard, lanes.limit
    own = lws.flags[LF_OWN]
    all_ok = True
    for lane in range(len(lws.width)):
        if not own[lane]:
            continue
        if limit >= 0 and hard[lane] > limit:
            # As the scalar engine's ``max_fallbacks``: a lane that needs more than the
            # warm start at too many steps is a loop too stiff for its control period.
            all_ok = False
            need[lane] = 2
            continue
        it_own = _newton_lane(lane, P, Aeta, G, qd, solver, stats, ws)
        if it_own >= 0:
            # One Newton step from the shared iterate: the lane was nearly solved, the
            # shared form only contracts slowly for a lane far from the group's mean (a
            # property of the group, not of the candidate: the paper's gains on one
            # condition of station-real needed this at 115 steps in one group and at none
            # alone). More than one: the step's solution was far from its warm start,
            # the sign of a loop too stiff for its control period, as a hand-back is for
            # the scalar engine. (A failed Newton is handed back: Python counts it.)
            if it_own > 1:
                hard[lane] += 1
            continue
        all_ok = False
        need[lane] = 1
        for i in range(12):
            for j in range(12):
                P[i, j, lane] = P_prev[i, j, lane]
    return all_ok


@njit(cache=True)
def _newton_lane(lane: int, P: F, Aeta: F, G: F, qd: F, solver: Any, stats: I64, ws: Any) -> int:
    """Newton-Kleinman iterations of one lane on its own closed loop, from its current P;
    returns how many it took, or -1 if they did not converge (P is then left as it was).

    The scalar kernel's routines on contiguous copies; the lane's Schur forms go to spare
    buffers (``cols[4]``, ``cols[5]``) so that the shared form stays in hand.
    """
    n = 12
    tol, max_iter = solver.tol, solver.max_iter
    mats, cols = ws.mats, ws.cols
    A, E, Acl, X = mats[K.M_A], mats[K.M_E], mats[K.M_ACL], mats[K.M_X]
    Pl, RES, PA, PE = mats[K.M_T1], mats[K.M_RES], mats[K.M_PE], mats[K.M_R1]
    Tf, Uf, Cf, Sf = cols[4], cols[5], cols[K.C_C], cols[K.C_TMP]
    Ae, Gl = mats[K.M_LU][:6, :6], mats[K.M_LU][6:, 6:]
    for i in range(n):
        for j in range(n):
            A[i, j] = 0.0
            E[i, j] = 0.0
            Pl[i, j] = P[i, j, lane]
    for i in range(6):
        A[2 * i, 2 * i + 1] = 1.0
        for j in range(6):
            Ae[i, j] = Aeta[i, j, lane]
            Gl[i, j] = G[i, j, lane]
            A[2 * i + 1, 2 * j + 1] = Ae[i, j]
            E[2 * i + 1, 2 * j + 1] = Gl[i, j]
    res = K.residual(Pl, Ae, Gl, qd, RES, PA, PE)
    ok = res <= tol
    it = 0
    while not ok and it < max_iter:
        it += 1
        K._matmul(E, Pl, Acl)
        for i in range(n):
            for j in range(n):
                Acl[i, j] = A[i, j] - Acl[i, j]
        max_re = K.schur(Acl, Tf, Uf, ws.vecs[K.V_WR], ws.vecs[K.V_WI], ws.work, ws.ints, ws.chars)
        stats[lane, K.S_SCHUR] += 1
        if not max_re < 0.0:
            break
        if not K.lyap_solve(Tf, Uf, RES, X, Cf, Sf):
            break
        for i in range(n):
            for j in range(n):
                Pl[i, j] += X[i, j]
        res_new = K.residual(Pl, Ae, Gl, qd, RES, PA, PE)
        if res_new > 0.5 * res and res_new > tol:
            break  # even a true Newton step stalls
        res = res_new
        ok = res <= tol
    stats[lane, K.S_ITERS] += it
    if not ok:
        return -1
    for i in range(n):
        for j in range(n):
            P[i, j, lane] = Pl[i, j]
    return it


@njit(cache=True, inline="always")
def _prepare_lane(
    lane: int,
    k: int,
    veh: Any,
    law: Any,
    loop: Any,
    traj: Any,
    est: Any,
    lanes: Any,
    lws: Any,
    ws: Any,
) -> bool:
    """Lane ``lane`` at step k: its state checked (an ended lane records its code), sensed,
    estimated (into ``x_est``), and its SDC model at the estimate into the lanes' A_eta, B_v
    and G; False if it ended here."""
    xk = traj.x[lane, k]
    coslim = veh.prm[K.P_COSLIM]
    code = check(xk, traj.z[k], loop.bound, coslim)
    yk = xk
    if code < 0:
        yk = sense(traj.x[lane], k, traj.meas[lane], loop, ws.vecs[K.V_YM])
        done = est.done[lane : lane + 1]
        out = traj.x_est[lane, k]
        yk = estimate(est, k, loop.dt, yk, traj.tau_cmd[lane], est.state[lane], done, out)
        if not ok_pitch(yk[8], coslim):
            code = EULER
    if code >= 0:
        lanes.done[lane] = code
        lanes.end[lane] = k
        return False
    Aeta, Bv, G = ws.m6[K.W_AETA], ws.m6[K.W_BV], ws.m6[K.W_G]
    sdc(yk, veh.prm, law.rd, Aeta, Bv, G, ws)
    Aeta_l, Bv_l, G_l = lws.g6[0], lws.g6[1], lws.g6[2]
    for i in range(6):
        for j in range(6):
            Aeta_l[i, j, lane] = Aeta[i, j]
            Bv_l[i, j, lane] = Bv[i, j]
            G_l[i, j, lane] = G[i, j]
    return True


@njit(cache=True, inline="always")
def _advance_lane(
    lane: int, k: int, P: F, veh: Any, law: Any, loop: Any, traj: Any, lws: Any, ws: Any
) -> int:
    """Lane ``lane``'s control, actuators and plant step at k, the scalar kernel's stages
    on its own A, B_v and P; -1 when it flies on, else its exit code (DONE at the horizon,
    EULER in a plant stage, NEED_SOLVE for a singular tracking system)."""
    n = 12
    A, Pl, Bv = ws.mats[K.M_A], ws.mats[K.M_X], ws.m6[K.W_BV]
    Aeta_l, Bv_l, G_l = lws.g6[0], lws.g6[1], lws.g6[2]
    G = ws.m6[K.W_G]
    xk = traj.x[lane, k]
    yk = traj.x_est[lane, k]  # the estimate ``_prepare_lane`` made
    for i in range(6):
        for j in range(6):
            Bv[i, j] = Bv_l[i, j, lane]
            G[i, j] = G_l[i, j, lane]
            A[2 * i + 1, 2 * j + 1] = Aeta_l[i, j, lane]
    for i in range(n):
        for j in range(n):
            Pl[i, j] = P[i, j, lane]
    tau_cmd, tau = traj.tau_cmd[lane], traj.tau[lane]
    j = min(k + loop.ahead, loop.n_steps)  # as the scalar loop (_loop.run)
    ffk = law.ff[j if law.ff_share > 0.0 else 0]
    if not control(Pl, A, Bv, G, yk, traj.z[j], traj.df[2 * k], ffk, law, veh.prm, tau_cmd[k], ws):
        return K.NEED_SOLVE
    actuate(tau_cmd, tau, k, loop, veh.prm, traj.thrust[lane], traj.thrust_cmd[lane])
    if k == loop.n_steps:
        return K.DONE
    hc = veh.has_cur[lane] != 0
    x_next = traj.x[lane, k + 1]
    ex = loop.extra
    tk = deliver(ex, k, loop.dt, tau[k], ex.params[lane], ex.state[lane], ex.out[lane])
    if not plant(xk, tk, k, traj.df, loop.dt, veh.prm_plant[lane], veh.cur[lane], hc, x_next, ws):
        return EULER
    return -1


@njit(cache=True, inline="always")
def _hand_back(width: W, k: int, lanes: Any) -> bool:
    """After a failed shared solve: lanes past their limit end too stiff; True if some are
    to be handed back for a full solve (``skip`` then marks the lanes solved at k)."""
    done, need, skip = lanes.done, lanes.need, lanes.skip
    handed = False
    for lane in range(len(width)):
        if need[lane] == 2:
            done[lane] = TOO_STIFF
            lanes.end[lane] = k
            need[lane] = 0
        elif need[lane]:
            handed = True
    if handed:
        for lane in range(len(width)):
            skip[lane] = 1 if (done[lane] == RUNNING and not need[lane]) else 0
    return handed


@njit(cache=True, nogil=True)
def run_lanes(
    k0: int,
    k_stop: int,
    halt: bool,
    veh: Any,
    law: Any,
    solver: Any,
    loop: Any,
    traj: Any,
    sol: tuple[F, F, F, I64],
    est: Any,
    lanes: Any,
    wss: tuple[Any, Any],
) -> tuple[int, int]:
    """Advance every running lane from step k0; returns (code, k).

    ``sol`` is (P, P_prev, P_prev2, stats), ``wss`` the lanes' and the scalar kernel's
    workspaces, the others ``_records``' (lane axes first).
    ``DONE`` when every lane has ended (``done[l]``: the scalar kernel's exit code, ``end[l]``
    the step it names, as the scalar kernel returns it). ``NEED_SOLVE`` when some lanes
    (``need``) need a full solve at step k: the caller solves them, sets ``skip`` for them
    (the kernel has set it for the lanes already solved at k) and calls again with k0 = k.
    Lanes in ``skip`` do not solve the Riccati equation at k0 (their P is that step's).
    ``hard`` counts each lane's hard steps (the caller adds its full solves); a lane past
    ``limit`` ends as ``TOO_STIFF``. At step ``k_stop`` (when k_stop > k0) the kernel returns
    ``PAUSED`` before touching that step, as the scalar kernel does: the caller may look at
    the lanes' trajectories so far (a pruning checkpoint) and call again with k0 = k_stop.
    With ``halt``, the kernel returns ``HALTED`` at the first step after a lane ended early
    (diverged, too stiff, a failed solve): a robust trial fails on any condition's failure,
    so its other conditions need not fly on.
    """
    lws, ws = wss
    L = len(lws.width)
    done, skip, need = lanes.done, lanes.skip, lanes.need
    A = ws.mats[K.M_A]
    act = lws.flags[LF_ACT]
    for k in range(k0, loop.n_steps + 1):
        if k == k_stop and k != k0:
            return K.PAUSED, k
        if halt:
            for lane in range(L):
                if done[lane] != RUNNING and done[lane] != K.DONE:
                    return HALTED, k
        running = 0
        for lane in range(L):
            act[lane] = 0
            if done[lane] == RUNNING and _prepare_lane(
                lane, k, veh, law, loop, traj, est, lanes, lws, ws
            ):
                act[lane] = 0 if (k == k0 and skip[lane]) else 1
                running += 1
        if running == 0:
            return K.DONE, k
        if k % loop.hold == 0:  # between solves P is held, as in the scalar kernel
            # Solutions behind this one (as the scalar kernel), one per solve.
            hist = min(max(k // loop.hold - 1, 0), 2)
            solved = riccati_lanes(
                sol, hist, lws.g6[0], lws.g6[2], law.qd, solver, lanes, act, lws, ws
            )
            if not solved and _hand_back(lws.width, k, lanes):
                return K.NEED_SOLVE, k
        for lane in range(L):
            skip[lane] = 0
        for i in range(12):
            for j in range(12):
                A[i, j] = 0.0
        for i in range(6):
            A[2 * i, 2 * i + 1] = 1.0
        for lane in range(L):
            if done[lane] != RUNNING:
                continue
            code = _advance_lane(lane, k, sol[0], veh, law, loop, traj, lws, ws)
            if code == K.NEED_SOLVE:
                # A singular tracking system: this lane's step needs a full solve.
                for other in range(L):
                    skip[other] = 1 if (done[other] == RUNNING and other != lane) else 0
                    need[other] = 1 if other == lane else 0
                return K.NEED_SOLVE, k
            if code >= 0:
                done[lane] = code
                lanes.end[lane] = k if code == K.DONE else k + 1
    return K.DONE, loop.n_steps
