"""Thrust allocation: the thruster forces that give a wrench, within each thruster's limits.

A vehicle with thrusters (``sim_core.thrusters``) has a configuration matrix ``B`` (6 x n,
n <= 12): the body wrench of thrusts ``f`` is ``B f``, each thrust within
``lo[i] <= f[i] <= hi[i]`` (``lo`` < 0 < ``hi``: a thruster's reverse and forward limits).
Two allocations, each written once here and called by both engines (``register_jitable``:
compiled into a numba caller, plain Python elsewhere):

- :func:`scale_mix` (the loop setting ``allocation: scale``): the pseudo-inverse mix
  ``B^+ tau``, scaled down as a whole when a thruster would pass its limit, so the wrench
  keeps its direction and shrinks. ArduSub's ``AP_Motors6DOF`` (its vectored-6DOF mix) does
  the same with a factor matrix and a common normalisation, per group of thrusters.
- :func:`lsq_mix` (``allocation: lsq``): the thrusts within their limits whose wrench comes
  closest to ``tau`` (least squares), and among those (when the thrusters are redundant, many
  give the same wrench) the ones of least sum of squares: Härkegård's sequential least-squares
  allocation (Härkegård, "Efficient active set algorithms for solving constrained least
  squares problems in aircraft control allocation", CDC 2002), each stage an active-set method
  over the thrusters' bounds. The delivered wrench is unique (the first stage's objective is
  strictly convex in ``B f``), and so are the thrusts (the second's is strictly convex in
  ``f``). Where the thrusters' redundancy (the null space of B) has at most two dimensions,
  as on the BlueROV2 Heavy's eight, the second stage is solved directly in that null space
  (:func:`_least_thrust_small`): in the navigation loop some thruster is at a limit on most
  steps, and the second stage's active set took three quarters of the solves (8.0 of 10.6 a
  call on the BlueROV2 survey, counted 2026-12-25). Checked against
  ``scipy.optimize.lsq_linear`` and the optimality conditions in
  ``tests/sim_core/test_allocation``.

Both start from the unconstrained least-norm mix ``B^+ tau``: when it is within the limits it
is the answer of both (exact, the most common case in flight), and the active sets are not
entered.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import register_jitable
from numpy.typing import NDArray

from sim_core.engines._cache import use_source_keyed_cache

use_source_keyed_cache()

F = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Iterations each active-set stage may take (each frees or fixes one thruster; a bound on
#: cycling in degenerate cases, never reached in the tests' 10,000 wrenches).
MAX_ITER = 64


@register_jitable
def _mix(pinv: F, tau: F, out: F) -> None:
    """out = pinv @ tau (n)."""
    for i in range(pinv.shape[0]):
        v = 0.0
        for m in range(6):
            v += pinv[i, m] * tau[m]
        out[i] = v


@register_jitable
def _within(f: F, lo: F, hi: F) -> bool:
    """Whether every thrust of ``f`` is within its bounds (a loop: numba compiles it)."""
    inside = True
    for i in range(f.shape[0]):
        inside = inside and lo[i] <= f[i] <= hi[i]
    return inside


@register_jitable
def scale_mix(tau: F, pinv: F, lo: F, hi: F, out: F) -> float:
    """The thrusts (into ``out``) of the pseudo-inverse mix ``pinv @ tau``, divided by the
    largest ratio of a thrust to its limit on its side when that ratio passes 1; returns the
    divisor (1: the wrench is delivered whole)."""
    _mix(pinv, tau, out)
    s = 1.0
    for i in range(out.shape[0]):
        v = out[i]
        r = v / hi[i] if v > 0.0 else (v / lo[i] if v < 0.0 else 0.0)
        if r > s:
            s = r
    if s > 1.0:
        for i in range(out.shape[0]):
            out[i] /= s
    return s


@register_jitable
def _free(status: I64, idx: I64) -> int:
    """The free thrusters' indices into ``idx`` (its first entries); returns how many."""
    nf = 0
    for i in range(status.shape[0]):
        if status[i] == 0:
            idx[nf] = i
            nf += 1
    return nf


@register_jitable
def _a(B: F, idx: I64, trans: bool, r: int, c: int) -> float:
    """Entry (r, c) of the free thrusters' columns ``A = B[:, idx]`` (6 x nf), or of its
    transpose: read in place, not copied (a copy is an allocation a solve)."""
    return float(B[c, idx[r]]) if trans else float(B[r, idx[c]])


@register_jitable
def _chol_solve(G: F, s: int, b: F, L: F, y: F) -> bool:
    """Solve G y = b (into ``y``) for the symmetric positive definite top-left ``s`` x ``s``
    of ``G`` by Cholesky (``L``: scratch as large); False when G is singular to working
    precision (a pivot below 1e-12 of the diagonal's largest), so that the caller falls back
    to the SVD."""
    big = 0.0
    for i in range(s):
        big = max(big, G[i, i])
    for j in range(s):
        d = G[j, j]
        for p in range(j):
            d -= L[j, p] * L[j, p]
        if d <= 1e-12 * big:
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, s):
            v = G[i, j]
            for p in range(j):
                v -= L[i, p] * L[j, p]
            L[i, j] = v / L[j, j]
    for i in range(s):
        v = b[i]
        for p in range(i):
            v -= L[i, p] * y[p]
        y[i] = v / L[i, i]
    for i in range(s - 1, -1, -1):
        v = y[i]
        for p in range(i + 1, s):
            v -= L[p, i] * y[p]
        y[i] = v / L[i, i]
    return True


@register_jitable
def _pinv_times(B: F, idx: I64, nf: int, trans: bool, b: F, out: F, work: F) -> None:
    """out = A^+ b for the free thrusters' columns A (``_a``: 6 x nf, or nf x 6 with
    ``trans``): by the normal equations of its smaller side when A has full rank there
    (A^T (A A^T)^-1 b, or (A^T A)^-1 A^T b), else by the SVD. The same least-norm
    least-squares solution, without an SVD in the common case (loops, not BLAS: at these
    sizes a library call costs more than the arithmetic). ``work``: the caller's scratch,
    ``_WORK`` long."""
    m = nf if trans else 6
    k = 6 if trans else nf
    wide = k >= m
    s = m if wide else k
    G = work[: _SIDE * _SIDE].reshape((_SIDE, _SIDE))
    L = work[_SIDE * _SIDE : 2 * _SIDE * _SIDE].reshape((_SIDE, _SIDE))
    rhs = work[2 * _SIDE * _SIDE : 2 * _SIDE * _SIDE + _SIDE]
    y = work[2 * _SIDE * _SIDE + _SIDE : 2 * _SIDE * _SIDE + 2 * _SIDE]
    for i in range(s):
        for j in range(i + 1):
            v = 0.0
            if wide:
                for c in range(k):
                    v += _a(B, idx, trans, i, c) * _a(B, idx, trans, j, c)
            else:
                for r in range(m):
                    v += _a(B, idx, trans, r, i) * _a(B, idx, trans, r, j)
            G[i, j] = v
            G[j, i] = v
        if wide:
            rhs[i] = b[i]
        else:
            v = 0.0
            for r in range(m):
                v += _a(B, idx, trans, r, i) * b[r]
            rhs[i] = v
    if not _chol_solve(G, s, rhs, L, y):
        A = np.empty((m, k))  # rank-deficient: rare, so the SVD's allocations are fine
        for r in range(m):
            for c in range(k):
                A[r, c] = _a(B, idx, trans, r, c)
        sol = np.linalg.pinv(A) @ np.ascontiguousarray(b[:m])
        for c in range(k):
            out[c] = sol[c]
        return
    if not wide:
        for c in range(k):
            out[c] = y[c]
        return
    for c in range(k):
        v = 0.0
        for r in range(m):
            v += _a(B, idx, trans, r, c) * y[r]
        out[c] = v


@register_jitable
def _step_to(f: F, x: F, idx: I64, nf: int, lo: F, hi: F, status: I64, tol: float) -> bool:
    """Move the free thrusts ``f[idx[:nf]]`` towards ``x`` as far as the bounds allow; a
    thrust that meets its bound is fixed there. True when ``x`` was reached (no bound met)."""
    alpha = 1.0
    block = -1
    side = 0
    for j in range(nf):
        i = idx[j]
        d = x[j] - f[i]
        if x[j] > hi[i] + tol and d > 0.0:
            a = (hi[i] - f[i]) / d
            if a < alpha:
                alpha, block, side = a, i, 1
        elif x[j] < lo[i] - tol and d < 0.0:
            a = (lo[i] - f[i]) / d
            if a < alpha:
                alpha, block, side = a, i, -1
    if block < 0:
        for j in range(nf):
            i = idx[j]
            f[i] = min(max(x[j], lo[i]), hi[i])
        return True
    alpha = max(alpha, 0.0)
    for j in range(nf):
        i = idx[j]
        f[i] = min(max(f[i] + alpha * (x[j] - f[i]), lo[i]), hi[i])
    f[block] = hi[block] if side > 0 else lo[block]
    status[block] = side
    return False


@register_jitable
def _residual(B: F, f: F, tau: F, out: F) -> None:
    """out = B f - tau (6)."""
    for m in range(6):
        v = -tau[m]
        for i in range(B.shape[1]):
            v += B[m, i] * f[i]
        out[m] = v


@register_jitable
def _release(B: F, y: F, f: F, c: float, status: I64, tol: float) -> bool:
    """Free the fixed thrust whose bound holds the optimum back the most, by the optimality
    conditions' h = c f + B^T y (h_i must be >= 0 at a lower bound, <= 0 at an upper);
    False when none does (the point is optimal)."""
    worst, pull = -1, tol
    for i in range(B.shape[1]):
        if status[i] == 0:
            continue
        h = c * f[i]
        for m in range(6):
            h += B[m, i] * y[m]
        v = -h if status[i] < 0 else h
        if v > pull:
            worst, pull = i, v
    if worst < 0:
        return False
    status[worst] = 0
    return True


@register_jitable
def _closest(
    B: F, tau: F, lo: F, hi: F, f: F, status: I64, tol: float, idx: I64, vec: F, work: F
) -> None:
    """Stage 1: the thrusts ``f`` (a feasible start, with ``status`` -1/0/+1 for at the lower
    bound, free, at the upper) moved to a minimiser of ||B f - tau|| within the bounds
    (``idx``, ``vec`` (3 n + 18) and ``work``: scratch)."""
    n = B.shape[1]
    d, x, res = vec[:n], vec[n : 2 * n], vec[3 * n : 3 * n + 6]
    for _ in range(MAX_ITER):
        nf = _free(status, idx)
        if nf > 0:
            # The least change of the free thrusts that best closes the residual B f - tau.
            _residual(B, f, tau, res)
            _pinv_times(B, idx, nf, False, res, d, work)
            for j in range(nf):
                x[j] = f[idx[j]] - d[j]
            if not _step_to(f, x, idx, nf, lo, hi, status, tol):
                continue
        # At the fixed thrusts, the gradient B^T (B f - tau): h = g.
        _residual(B, f, tau, res)
        if not _release(B, res, f, 0.0, status, tol):
            return


@register_jitable
def _least_thrust(
    B: F, lo: F, hi: F, f: F, status: I64, tol: float, idx: I64, vec: F, work: F
) -> None:
    """Stage 2: from a feasible ``f``, the thrusts of least sum of squares that give the same
    wrench ``B f`` within the bounds (``status`` as in stage 1; the rest scratch)."""
    n = B.shape[1]
    x, ff = vec[n : 2 * n], vec[2 * n : 3 * n]
    w, nu = vec[3 * n + 6 : 3 * n + 12], vec[3 * n + 12 : 3 * n + 18]
    for _ in range(MAX_ITER):
        nf = _free(status, idx)
        for j in range(nf):
            ff[j] = f[idx[j]]
        if nf > 0:
            # The free thrusts' least-norm point on the wrench kept: B_F^+ (B_F ff).
            for m in range(6):
                v = 0.0
                for j in range(nf):
                    v += B[m, idx[j]] * ff[j]
                w[m] = v
            _pinv_times(B, idx, nf, False, w, x, work)
            if not _step_to(f, x, idx, nf, lo, hi, status, tol):
                continue
            for j in range(nf):
                ff[j] = f[idx[j]]
            # The multipliers: nu from f_F = B_F^T nu (least squares), a bound's
            # f_i - (B^T nu)_i: h = f - B^T nu.
            _pinv_times(B, idx, nf, True, ff, nu, work)
        else:
            for m in range(6):
                nu[m] = 0.0
        for m in range(6):
            nu[m] = -nu[m]
        if not _release(B, nu, f, 1.0, status, tol):
            return


@register_jitable
def _feasible(e: F, k: int, b_hi: F, b_lo: F, z0: float, z1: float, tol: float) -> bool:
    """Whether the null-space step ``z`` keeps every thrust within its bounds:
    b_lo[i] <= e[i] . z <= b_hi[i] (to ``tol``)."""
    for i in range(b_hi.shape[0]):
        v = e[i, 0] * z0 + (e[i, 1] * z1 if k == 2 else 0.0)
        if v > b_hi[i] + tol or v < b_lo[i] - tol:
            return False
    return True


@register_jitable
def _nearest_in_polygon(e: F, b_hi: F, b_lo: F, tol: float) -> tuple[bool, float, float]:
    """The point z of the polygon b_lo <= e z <= b_hi (rows: thrusters; two columns) nearest
    the origin, the origin itself being outside: the nearest of the bounds' lines' feet from
    the origin and their crossings that lies inside (to ``tol``); False when none does."""
    n = e.shape[0]
    best, z0, z1, found = np.inf, 0.0, 0.0, False
    # Each bound's line a . z = b (a thruster's upper and lower), its foot from the origin.
    for q in range(2 * n):
        i = q % n
        a0, a1 = e[i, 0], e[i, 1]
        b = b_hi[i] if q < n else b_lo[i]
        aa = a0 * a0 + a1 * a1
        if aa < 1e-24:
            continue
        c0, c1 = a0 * b / aa, a1 * b / aa
        d = c0 * c0 + c1 * c1
        if d < best and _feasible(e, 2, b_hi, b_lo, c0, c1, tol):
            best, z0, z1, found = d, c0, c1, True
    # The vertices: two lines' crossings.
    for q in range(2 * n):
        i = q % n
        a0, a1 = e[i, 0], e[i, 1]
        b = b_hi[i] if q < n else b_lo[i]
        for r in range(q + 1, 2 * n):
            j = r % n
            g0, g1 = e[j, 0], e[j, 1]
            det = a0 * g1 - a1 * g0
            if abs(det) < 1e-12 * (abs(a0) + abs(a1)) * (abs(g0) + abs(g1)) + 1e-300:
                continue  # parallel (a thruster's own two bounds, or twins)
            h = b_hi[j] if r < n else b_lo[j]
            c0 = (b * g1 - a1 * h) / det
            c1 = (a0 * h - b * g0) / det
            d = c0 * c0 + c1 * c1
            if d < best and _feasible(e, 2, b_hi, b_lo, c0, c1, tol):
                best, z0, z1, found = d, c0, c1, True
    return found, z0, z1


@register_jitable
def _least_thrust_small(B: F, pinv: F, lo: F, hi: F, f: F, tol: float, vec: F) -> bool:
    """Stage 2 where the thrusters' redundancy is at most two-dimensional (the null space of
    B: eight thrusters of full rank, as the BlueROV2 Heavy's, or seven, or six), solved
    directly instead of by the active set: every thrust vector of the wrench ``w = B f`` is
    ``f_p + E z`` with ``f_p = B^+ w`` (the least-norm one) and ``E`` an orthonormal basis of
    the null space, and ``f_p`` is orthogonal to it, so ``|f|^2 = |f_p|^2 + |z|^2``: the
    answer is the point of the polygon (a segment in one dimension) of the bounds' ``z``
    nearest the origin, which is the origin, the foot on an edge's line or a vertex; the
    nearest feasible of those. False (``f`` untouched) when the redundancy is larger or no
    candidate passes the bounds' test to ``tol`` (rounding on a degenerate polygon): the
    active set then takes over."""
    n = B.shape[1]
    w, fp = vec[:6], vec[6 : 6 + n]
    for m in range(6):
        v = 0.0
        for i in range(n):
            v += B[m, i] * f[i]
        w[m] = v
    _mix(pinv, w, fp)
    # The projector on the null space, I - B^+ B; its trace is the null space's dimension.
    P = np.empty((n, n))
    trace = 0.0
    for i in range(n):
        for j in range(n):
            v = 0.0
            for m in range(6):
                v += pinv[i, m] * B[m, j]
            P[i, j] = (1.0 if i == j else 0.0) - v
        trace += P[i, i]
    k = round(trace)
    if k == 0:
        return True  # one thrust vector gives w: stage 1's
    if k > 2:
        return False
    # An orthonormal basis from the projector's columns (Gram-Schmidt, the largest first).
    e = np.zeros((n, 2))
    for c in range(k):
        best, pick, along = 0.0, -1, 0.0
        for j in range(n):
            t = 0.0  # the column's share along the first basis vector, for the second
            if c == 1:
                for i in range(n):
                    t += e[i, 0] * P[i, j]
            v2 = 0.0
            for i in range(n):
                u = P[i, j] - t * e[i, 0]
                v2 += u * u
            if v2 > best:
                best, pick, along = v2, j, t
        if pick < 0 or best < 1e-12:
            return False
        norm = np.sqrt(best)
        for i in range(n):
            e[i, c] = (P[i, pick] - along * e[i, 0]) / norm
    b_hi, b_lo = vec[6 + n : 6 + 2 * n], vec[6 + 2 * n : 6 + 3 * n]
    for i in range(n):
        b_hi[i] = hi[i] - fp[i]
        b_lo[i] = lo[i] - fp[i]
    z0, z1, found = 0.0, 0.0, _feasible(e, k, b_hi, b_lo, 0.0, 0.0, tol)
    if not found and k == 1:
        # A segment: its end nearest the origin.
        left, right = -np.inf, np.inf
        for i in range(n):
            a = e[i, 0]
            if abs(a) > 1e-12:
                u, v = b_hi[i] / a, b_lo[i] / a
                left, right = max(left, min(u, v)), min(right, max(u, v))
        if left <= right + tol:
            z0 = min(max(0.0, left), right)
            found = _feasible(e, k, b_hi, b_lo, z0, 0.0, tol)
    elif not found:
        found, z0, z1 = _nearest_in_polygon(e, b_hi, b_lo, tol)
    if not found:
        return False
    for i in range(n):
        v = fp[i] + e[i, 0] * z0 + (e[i, 1] * z1 if k == 2 else 0.0)
        f[i] = min(max(v, lo[i]), hi[i])
    return True


#: The side of the largest normal matrix a solve forms (6, or n of up to 12 thrusters) and
#: the scratch ``_pinv_times`` takes: G and its Cholesky factor, the right side and y.
_SIDE = 12
_WORK = 2 * _SIDE * _SIDE + 2 * _SIDE


@register_jitable
def lsq_mix(tau: F, B: F, pinv: F, lo: F, hi: F, start: F, out: F) -> None:
    """The thrusts (into ``out``) within ``lo``..``hi`` whose wrench ``B f`` is closest to
    ``tau``, the least sum of squares among them (the module's docstring). ``start``: the
    last step's thrusts (may be ``out`` itself; zeros: none), whose bounds the active sets
    start from (measured on the BlueROV2 survey: about nine solves a step either way, so
    the start saves little; the answer is the same, it is unique). The scratch of both
    stages is allocated once a call (two arrays, not the dozens of small ones a solve
    would make: in this loop most steps enter the active sets)."""
    n = B.shape[1]
    mix = np.empty(n)
    _mix(pinv, tau, mix)
    if _within(mix, lo, hi):
        for i in range(n):
            out[i] = mix[i]
        return
    scale = 0.0
    for i in range(n):
        scale = max(scale, hi[i], -lo[i])
    tol = 1e-12 * scale
    ints = np.zeros(2 * n, dtype=np.int64)
    status, idx = ints[:n], ints[n:]
    floats = np.empty(4 * n + 18 + _WORK)
    f, vec, work = floats[:n], floats[n : 4 * n + 18], floats[4 * n + 18 :]
    held = 0
    for i in range(n):
        f[i] = min(max(start[i], lo[i]), hi[i])
        if f[i] >= hi[i] - tol:
            f[i], status[i] = hi[i], 1
            held += 1
        elif f[i] <= lo[i] + tol:
            f[i], status[i] = lo[i], -1
            held += 1
    if held == 0:
        # No bound to start from: the mix clipped to the bounds, the clipped thrusts fixed.
        for i in range(n):
            f[i] = min(max(mix[i], lo[i]), hi[i])
            status[i] = 1 if mix[i] >= hi[i] else (-1 if mix[i] <= lo[i] else 0)
    _closest(B, tau, lo, hi, f, status, tol, idx, vec, work)
    if not _least_thrust_small(B, pinv, lo, hi, f, tol, work):
        _least_thrust(B, lo, hi, f, status, tol, idx, vec, work)
    for i in range(n):
        out[i] = f[i]


@njit(cache=True)
def allocate_many(taus: F, B: F, lo: F, hi: F, lsq: bool, warm: bool = False) -> F:
    """The thrusts (rows) of each wrench of ``taus`` (rows) by :func:`lsq_mix` or, without
    ``lsq``, :func:`scale_mix` (the tests' and the benchmark's batches); ``warm``: each
    wrench's search starts from the one before's thrusts, as in flight."""
    pinv = np.asarray(np.linalg.pinv(B), dtype=np.float64)
    out = np.empty((taus.shape[0], B.shape[1]))
    none = np.zeros(B.shape[1])
    for k in range(taus.shape[0]):
        if lsq:
            lsq_mix(taus[k], B, pinv, lo, hi, out[k - 1] if warm and k > 0 else none, out[k])
        else:
            scale_mix(taus[k], pinv, lo, hi, out[k])
    return out
