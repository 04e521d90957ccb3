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
  ``f``). Checked against ``scipy.optimize.lsq_linear`` in ``tests/sim_core/test_allocation``.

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
def _columns(B: F, status: I64) -> tuple[F, I64]:
    """The free thrusters' columns of ``B`` and their indices."""
    n = B.shape[1]
    nf = 0
    for i in range(n):
        if status[i] == 0:
            nf += 1
    idx = np.empty(nf, dtype=np.int64)
    j = 0
    for i in range(n):
        if status[i] == 0:
            idx[j] = i
            j += 1
    cols = np.empty((6, nf))
    for m in range(6):
        for j in range(nf):
            cols[m, j] = B[m, idx[j]]
    return cols, idx


@register_jitable
def _chol_solve(G: F, b: F) -> tuple[bool, F]:
    """Solve G y = b for a symmetric positive definite G (k x k, small) by Cholesky; False
    when G is singular to working precision (a pivot below 1e-12 of the diagonal's largest),
    so that the caller falls back to the SVD."""
    k = G.shape[0]
    L = np.zeros((k, k))
    big = 0.0
    for i in range(k):
        big = max(big, G[i, i])
    for j in range(k):
        d = G[j, j]
        for p in range(j):
            d -= L[j, p] * L[j, p]
        if d <= 1e-12 * big:
            return False, b
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, k):
            v = G[i, j]
            for p in range(j):
                v -= L[i, p] * L[j, p]
            L[i, j] = v / L[j, j]
    y = np.empty(k)
    for i in range(k):
        v = b[i]
        for p in range(i):
            v -= L[i, p] * y[p]
        y[i] = v / L[i, i]
    for i in range(k - 1, -1, -1):
        v = y[i]
        for p in range(i + 1, k):
            v -= L[p, i] * y[p]
        y[i] = v / L[i, i]
    return True, y


@register_jitable
def _pinv_times(A: F, b: F) -> F:
    """A^+ b for a small A (m x k): by the normal equations of its smaller side when A has
    full rank there (A^T (A A^T)^-1 b, or (A^T A)^-1 A^T b), else by the SVD. The same
    least-norm least-squares solution, without an SVD in the common case (loops, not BLAS:
    at these sizes a library call costs more than the arithmetic)."""
    m, k = A.shape
    wide = k >= m
    s = m if wide else k
    G = np.empty((s, s))
    rhs = np.empty(s)
    for i in range(s):
        for j in range(i + 1):
            v = 0.0
            if wide:
                for c in range(k):
                    v += A[i, c] * A[j, c]
            else:
                for r in range(m):
                    v += A[r, i] * A[r, j]
            G[i, j] = v
            G[j, i] = v
        if wide:
            rhs[i] = b[i]
        else:
            v = 0.0
            for r in range(m):
                v += A[r, i] * b[r]
            rhs[i] = v
    ok, y = _chol_solve(G, rhs)
    if not ok:
        return np.linalg.pinv(A) @ b
    if not wide:
        return y
    out = np.zeros(k)
    for c in range(k):
        v = 0.0
        for r in range(m):
            v += A[r, c] * y[r]
        out[c] = v
    return out


@register_jitable
def _step_to(f: F, x: F, idx: I64, lo: F, hi: F, status: I64, tol: float) -> bool:
    """Move the free thrusts ``f[idx]`` towards ``x`` as far as the bounds allow; a thrust
    that meets its bound is fixed there. True when ``x`` was reached (no bound met)."""
    alpha = 1.0
    block = -1
    side = 0
    for j in range(idx.shape[0]):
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
        for j in range(idx.shape[0]):
            i = idx[j]
            f[i] = min(max(x[j], lo[i]), hi[i])
        return True
    alpha = max(alpha, 0.0)
    for j in range(idx.shape[0]):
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
def _closest(B: F, tau: F, lo: F, hi: F, f: F, status: I64, tol: float) -> None:
    """Stage 1: the thrusts ``f`` (a feasible start, with ``status`` -1/0/+1 for at the lower
    bound, free, at the upper) moved to a minimiser of ||B f - tau|| within the bounds."""
    res = np.empty(6)
    for _ in range(MAX_ITER):
        cols, idx = _columns(B, status)
        if idx.shape[0] > 0:
            # The least change of the free thrusts that best closes the residual B f - tau.
            _residual(B, f, tau, res)
            d = _pinv_times(cols, res)
            x = np.empty(idx.shape[0])
            for j in range(idx.shape[0]):
                x[j] = f[idx[j]] - d[j]
            if not _step_to(f, x, idx, lo, hi, status, tol):
                continue
        # At the fixed thrusts, the gradient B^T (B f - tau): h = g.
        _residual(B, f, tau, res)
        if not _release(B, res, f, 0.0, status, tol):
            return


@register_jitable
def _least_thrust(B: F, lo: F, hi: F, f: F, status: I64, tol: float) -> None:
    """Stage 2: from a feasible ``f``, the thrusts of least sum of squares that give the same
    wrench ``B f`` within the bounds (``status`` as in stage 1)."""
    for _ in range(MAX_ITER):
        cols, idx = _columns(B, status)
        nf = idx.shape[0]
        ff = np.empty(nf)
        for j in range(nf):
            ff[j] = f[idx[j]]
        if nf > 0:
            # The free thrusts' least-norm point on the wrench kept: B_F^+ (B_F ff).
            w = np.zeros(6)  # B_F ff by loops: numba's ``@`` is a BLAS call, dearer here
            for m in range(6):
                for j in range(nf):
                    w[m] += cols[m, j] * ff[j]
            x = _pinv_times(cols, w)
            if not _step_to(f, x, idx, lo, hi, status, tol):
                continue
            for j in range(nf):
                ff[j] = f[idx[j]]
        # The multipliers: nu from f_F = B_F^T nu (least squares), a bound's f_i - (B^T nu)_i:
        # h = f - B^T nu.
        nu = _pinv_times(np.ascontiguousarray(cols.T), ff) if nf > 0 else np.zeros(6)
        if not _release(B, -nu, f, 1.0, status, tol):
            return


@register_jitable
def lsq_mix(tau: F, B: F, pinv: F, lo: F, hi: F, start: F, out: F) -> None:
    """The thrusts (into ``out``) within ``lo``..``hi`` whose wrench ``B f`` is closest to
    ``tau``, the least sum of squares among them (the module's docstring). ``start``: the
    last step's thrusts (may be ``out`` itself; zeros: none), whose bounds the active sets
    start from (measured on the BlueROV2 survey: about nine solves a step either way, so
    the start saves little; the answer is the same, it is unique)."""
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
    status = np.zeros(n, dtype=np.int64)
    f = np.empty(n)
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
    _closest(B, tau, lo, hi, f, status, tol)
    _least_thrust(B, lo, hi, f, status, tol)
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
