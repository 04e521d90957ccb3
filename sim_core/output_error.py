"""Output-error refinement of an identified vehicle: the parameters, and the state where each
stretch of the log starts, that make simulated runs of the logged wrench reproduce the
logged motion (Fossen 2021, ch. 8; the output-error method of Jategaonkar's *Flight Vehicle
System Identification*, ch. 4).

Why: inverse-dynamics least squares (``sim_core.identify.fit``) takes the velocities'
derivatives from noisy measurements, so its regressors carry noise and its estimates are
biased. Here the model is integrated from the wrench alone (which the log gives exactly) and
compared with what the sensors measured, so their noise enters the residuals only.

How: the log is cut into segments (multiple shooting: a run of minutes would drift with the
smallest error of a parameter, and a diverging one would give no gradient); each segment
starts from its own state (body velocities and attitude, 9 numbers), fitted with the
parameters. The model is integrated by RK4 at the log's step, the wrench held over each step
(as the simulator and a thruster command do). ``scipy.optimize.least_squares`` (trust-region
reflective, bounded: added mass and damping keep their SNAME signs) solves it on a sparse
Jacobian (each segment's start touches its own residuals only), computed by forward
differences in compiled code. Each channel is weighted by its own noise, estimated from the
residuals of a first solve and solved again, until the noise of the estimate's own residuals
is the one it was weighted by (Jategaonkar's relaxation; the attitude in rad, velocities in
m/s and rad/s differ in unit and noise). The parameters' covariance is the inverse of the
weighted normal matrix with the segments' starts eliminated, inflated by the residuals'
autocorrelation (Bartlett) where the model does not explain everything.

The model is the one of ``sim_core.vehicle`` (M diagonal, the origin at the centre of
gravity) in the parameters' terms; ``tests/sim_core/test_identification.py`` checks it against
the simulator's plant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from sim_core.engines._cache import use_source_keyed_cache
from sim_core.identify import PARAMETERS, IdentificationError, effective_share
from sim_core.names import AXES, BODY_VELOCITIES

# Before the kernels here are decorated (numba picks a function's cache folder then): the
# same folder as the fast engine's, whichever was imported first. Without it, a process that
# imported identification before the engine (the identify command, a service worker's fit)
# used another folder than ``sim_core.engines.warm`` had filled, and compiled all six
# kernels again (~30 s; measured in a fresh clone's test run, 2026-12-25). numba's own stamp
# of this file keeps its compiled code true to it; none of its kernels calls another file's.
use_source_keyed_cache()

Array = NDArray[np.float64]

#: The channels the fit compares, in the order of ``predict``'s columns: the attitude (rad),
#: the body velocities (m/s) and the body rates (rad/s).
CHANNELS = (*AXES[3:], *BODY_VELOCITIES)
#: Where each parameter group starts in the full parameter vector (``PARAMETERS``' order).
_ADD, _LIN, _QUAD, _RES = 0, 6, 12, 18
#: The final solve's tolerances (cost, step, gradient): 1e-10 and 1e-12 move no estimate by more
#: than 0.02 of its standard error (measured on a 5-minute log, 2026-12-24).
TOL = 1e-8
#: Weighted solves at most, each with the noise of the one before's residuals, and the change
#: of every channel's noise under which it has settled.
RELAXATIONS, RELAXED = 4, 0.1
#: Gauss-Newton steps of a segment's start for each candidate: to convergence (it stops when
#: a step no longer lowers the residual), so that the residuals are a function of the
#: parameters alone, as ``least_squares`` needs them; from the last solution 2-3 suffice.
INNER_ITERATIONS = 12


@njit(cache=True)
def _accel(
    th: Array, rigid: Array, tau: Array, nu: Array, sph: float, cph: float, sth: float,
    cth: float, out: Array,
) -> None:  # fmt: skip
    """nu_dot = M^-1 (tau - C(nu) nu - D(nu) nu - g(eta2)), M = diag(rigid - X_udot ..); the
    roll's and pitch's sines and cosines are the caller's (``_deriv`` needs them too: the
    transcendental calls are most of a step's cost)."""
    m1 = rigid[0] - th[_ADD]
    m2 = rigid[1] - th[_ADD + 1]
    m3 = rigid[2] - th[_ADD + 2]
    i1 = rigid[3] - th[_ADD + 3]
    i2 = rigid[4] - th[_ADD + 4]
    i3 = rigid[5] - th[_ADD + 5]
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    c0 = m3 * w * q - m2 * v * r
    c1 = -m3 * w * p + m1 * u * r
    c2 = m2 * v * p - m1 * u * q
    c3 = (m3 - m2) * w * v + (i3 - i2) * r * q
    c4 = (m1 - m3) * u * w + (i1 - i3) * p * r
    c5 = (m2 - m1) * u * v + (i2 - i1) * p * q
    wb, bx, by, bz = th[_RES], th[_RES + 1], th[_RES + 2], th[_RES + 3]
    g0 = wb * sth
    g1 = -wb * cth * sph
    g2 = -wb * cth * cph
    g3 = by * cth * cph - bz * cth * sph
    g4 = -bz * sth - bx * cth * cph
    g5 = bx * cth * sph + by * sth
    cs = (c0, c1, c2, c3, c4, c5)
    gs = (g0, g1, g2, g3, g4, g5)
    ms = (m1, m2, m3, i1, i2, i3)
    for i in range(6):
        x = nu[i]
        d = -(th[_LIN + i] + th[_QUAD + i] * abs(x)) * x
        out[i] = (tau[i] - cs[i] - d - gs[i]) / ms[i]


@njit(cache=True)
def _deriv(th: Array, rigid: Array, tau: Array, s: Array, out: Array) -> None:
    """The 9-state's derivative: s = (nu, phi, theta, psi)."""
    sph, cph = math.sin(s[6]), math.cos(s[6])
    sth, cth = math.sin(s[7]), math.cos(s[7])
    _accel(th, rigid, tau, s[:6], sph, cph, sth, cth, out[:6])
    tth = sth / cth
    p, q, r = s[3], s[4], s[5]
    out[6] = p + sph * tth * q + cph * tth * r
    out[7] = cph * q - sph * r
    out[8] = (sph * q + cph * r) / cth


@njit(cache=True)
def _run(
    th: Array, rigid: Array, tau: Array, dt: float, k0: int, n: int, s0: Array, out: Array
) -> None:
    """Integrate from row ``k0`` over ``n`` rows (RK4, the wrench held over each step);
    ``out`` (n, 9): the predicted channels (``CHANNELS``) at each row."""
    s = s0.copy()
    k1 = np.empty(9)
    k2 = np.empty(9)
    k3 = np.empty(9)
    k4 = np.empty(9)
    tmp = np.empty(9)
    for j in range(n):
        out[j, 0] = s[6]
        out[j, 1] = s[7]
        out[j, 2] = s[8]
        for i in range(6):
            out[j, 3 + i] = s[i]
        if j == n - 1:
            break
        tk = tau[k0 + j]
        _deriv(th, rigid, tk, s, k1)
        for i in range(9):
            tmp[i] = s[i] + 0.5 * dt * k1[i]
        _deriv(th, rigid, tk, tmp, k2)
        for i in range(9):
            tmp[i] = s[i] + 0.5 * dt * k2[i]
        _deriv(th, rigid, tk, tmp, k3)
        for i in range(9):
            tmp[i] = s[i] + dt * k3[i]
        _deriv(th, rigid, tk, tmp, k4)
        for i in range(9):
            s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if abs(s[7]) > 1.5 or not math.isfinite(s[0]):
            for jj in range(j + 1, n):
                for c in range(9):
                    out[jj, c] = 1e6  # a run that left the model's range: a large residual
            break


@njit(cache=True, inline="always")
def _weighted(pred: Array, meas: Array, w: Array, a: int, b: int) -> float:
    """One weighted residual: 0 where nothing was measured, an angle's difference wrapped."""
    m = meas[a, b]
    if math.isnan(m):
        return 0.0
    d = pred[a, b] - m
    if b < 3:
        d = (d + math.pi) % (2.0 * math.pi) - math.pi
    return float(d / w[b])


@njit(cache=True)
def _start_columns(
    th: Array,
    rigid: Array,
    tau: Array,
    dt: float,
    k0: int,
    n: int,
    s0: Array,
    meas: Array,
    w: Array,
    base: Array,
    pert: Array,
    js: Array,
    r: Array,
) -> None:
    """A segment's weighted residuals ``r`` (n * 9) at start ``s0`` and their derivatives
    by the start, ``js`` (n * 9, 9), by forward differences."""
    _run(th, rigid, tau, dt, k0, n, s0, base)
    for a in range(n):
        for b in range(9):
            r[9 * a + b] = _weighted(base, meas, w, a, b)
    sp = s0.copy()
    for c in range(9):
        h = 1e-6 * (abs(sp[c]) + 1e-2)
        sp[c] = s0[c] + h
        _run(th, rigid, tau, dt, k0, n, sp, pert)
        sp[c] = s0[c]
        for a in range(n):
            for b in range(9):
                js[9 * a + b, c] = (_weighted(pert, meas, w, a, b) - r[9 * a + b]) / h


@njit(cache=True)
def _fit_start(
    th: Array,
    rigid: Array,
    tau: Array,
    dt: float,
    k0: int,
    n: int,
    s0: Array,
    meas: Array,
    w: Array,
    iterations: int,
    base: Array,
    pert: Array,
    js: Array,
    r: Array,
) -> bool:
    """The segment's start that best fits its measurements for these parameters:
    Levenberg-Marquardt from ``s0`` (in place; the last solution, so a few steps converge;
    the damping grows where a step would not lower the residual, so a start far off still
    converges, and the residuals are a function of the parameters alone).

    Returns whether ``r`` and ``js`` hold ``_start_columns`` at the final ``s0`` (the last
    step was refused, as at convergence), so the caller need not integrate them again."""
    r_try = np.empty(9 * n)
    lam = 1e-3
    current = False
    for _ in range(iterations):
        _start_columns(th, rigid, tau, dt, k0, n, s0, meas, w, base, pert, js, r)
        current = True
        cost = float(r @ r)
        a = js.T @ js
        g = js.T @ r
        improved = False
        new = cost
        for _ in range(8):
            m = a.copy()
            for i in range(9):
                m[i, i] += lam * (a[i, i] + 1e-12)
            step = np.linalg.solve(m, -g)
            if -float(g @ step) < 1e-10 * cost:
                break  # the linear model promises nothing more: converged
            trial = s0 + step
            _run(th, rigid, tau, dt, k0, n, trial, pert)
            for aa in range(n):
                for b in range(9):
                    r_try[9 * aa + b] = _weighted(pert, meas, w, aa, b)
            new = float(r_try @ r_try)
            if new < cost:
                s0[:] = trial
                current = False
                lam = max(lam / 3.0, 1e-9)
                improved = True
                break
            lam *= 4.0
        if not improved or cost - new < 1e-12 * cost:
            break
    return current


@njit(cache=True, parallel=True)
def _project(
    th: Array,
    rigid: Array,
    tau: Array,
    dt: float,
    starts: np.ndarray,
    lengths: np.ndarray,
    offsets: np.ndarray,
    s0: Array,
    meas: Array,
    w: Array,
    free: np.ndarray,
    h_th: Array,
    iterations: int,
    want_jac: bool,
    res: Array,
    jac: Array,
    js_all: Array,
) -> None:
    """Variable projection (Golub and Pereyra): for these parameters, each segment's start
    fitted (``_fit_start``, ``s0`` in place), its weighted residuals into ``res`` and, if
    ``want_jac``, the residuals' derivatives by the free parameters with the starts' share
    projected out, ``J_th - J_s (J_s^T J_s)^-1 J_s^T J_th``, into ``jac`` (forward
    differences). The segments are independent: one thread each (``prange``).

    ``js_all`` (rows * 9, 9) keeps each segment's start columns between calls: with
    ``iterations`` 0 (the Jacobian asked where the residuals were just fitted) they and
    ``res`` are the last call's, at the same parameters, starts and weights."""
    for g in prange(len(starts)):
        n, k0, row = lengths[g], starts[g], 9 * offsets[g]
        mg = meas[offsets[g] : offsets[g] + n]
        base = np.empty((n, 9))
        pert = np.empty((n, 9))
        js = js_all[row : row + 9 * n]
        r = res[row : row + 9 * n]
        if iterations > 0:
            current = _fit_start(
                th, rigid, tau, dt, k0, n, s0[g], mg, w, iterations, base, pert, js, r
            )
            if not current:
                _start_columns(th, rigid, tau, dt, k0, n, s0[g], mg, w, base, pert, js, r)
        if not want_jac:
            continue
        jt = np.empty((9 * n, len(free)))
        tp = th.copy()
        for c in range(len(free)):
            j = free[c]
            tp[j] = th[j] + h_th[c]
            _run(tp, rigid, tau, dt, k0, n, s0[g], pert)
            tp[j] = th[j]
            for a in range(n):
                for b in range(9):
                    jt[9 * a + b, c] = (_weighted(pert, mg, w, a, b) - r[9 * a + b]) / h_th[c]
        coef = np.linalg.lstsq(js, jt)[0]
        jac[row : row + 9 * n] = jt - js @ coef


@dataclass(frozen=True)
class Segments:
    """The log cut for the fit: each segment's first row and length, the measured channels
    (rows, 9; NaN where a channel has no sample) and the wrench held over each row."""

    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]
    measured: Array
    tau: Array
    dt: float

    @property
    def rows(self) -> int:
        return int(self.lengths.sum())

    def row_index(self) -> NDArray[np.int64]:
        """The log's row of each stacked row."""
        return np.concatenate(
            [np.arange(s, s + n) for s, n in zip(self.starts, self.lengths, strict=True)]
        )


def cut(measured: Array, tau: Array, dt: float, segment_s: float) -> Segments:
    """Segments of ``segment_s`` (the last one takes the remainder), overlapping by one row
    (a segment ends where the next starts), over the whole log."""
    n = len(measured)
    size = max(10, round(segment_s / dt))
    starts = list(range(0, max(n - 1, 1), size))
    if len(starts) > 1 and n - 1 - starts[-1] < size // 2:
        starts.pop()  # a short tail joins the segment before it
    ends = [*starts[1:], n - 1]
    return Segments(
        starts=np.asarray(starts, dtype=np.int64),
        lengths=np.asarray([e - s + 1 for s, e in zip(starts, ends, strict=True)], dtype=np.int64),
        measured=np.ascontiguousarray(measured, dtype=np.float64),
        tau=np.ascontiguousarray(tau, dtype=np.float64),
        dt=float(dt),
    )


@dataclass(frozen=True)
class Refined:
    """What ``refine`` found: the full parameter vector (``PARAMETERS``' order), the fitted
    ones' standard errors and correlation, each channel's noise (the residuals' RMS), the
    segments' starts, and whether the solver converged."""

    theta: Array
    names: tuple[str, ...]
    std_errors: Array
    correlation: Array
    covariance: Array
    sigma: Array
    #: Each channel's residual RMS at the solution (in its unit).
    rms: Array
    starts: Array
    converged: bool
    message: str
    iterations: int
    #: Each stacked row's residuals (simulated minus measured, in each channel's unit; an
    #: angle's wrapped), NaN where the channel was not measured: the fit page's traces.
    residuals: Array


def _wrap(d: Array) -> Array:
    """Angle differences into [-pi, pi) (psi's residual across the wrap)."""
    return np.asarray((d + np.pi) % (2.0 * np.pi) - np.pi)


def _bounds(names: Sequence[str], rigid: Array) -> tuple[Array, Array]:
    """Added mass and damping keep their SNAME signs (<= 0); an added mass no larger than
    ten times the rigid body's (M stays positive); the restoring terms are free."""
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    for c, name in enumerate(names):
        j = PARAMETERS.index(name)
        if j < _RES:
            hi[c] = 0.0
        if j < _LIN:
            lo[c] = -10.0 * rigid[j]
    return lo, hi


class _Projected:
    """The variable-projection problem of one log: the residuals and Jacobian of the free
    parameters, each segment's start fitted for every candidate (kept in ``s0`` between
    calls, so that the next candidate's fit starts from it)."""

    def __init__(
        self, seg: Segments, theta0: Array, rigid: Array, names: Sequence[str], starts: Array
    ) -> None:
        self.seg = seg
        self.free = np.asarray([PARAMETERS.index(n) for n in names], dtype=np.int64)
        self.meas = np.ascontiguousarray(seg.measured[seg.row_index()])
        self.mask = np.isfinite(self.meas).reshape(-1)
        self.lo, self.hi = _bounds(names, rigid)
        self.rigid = np.ascontiguousarray(rigid, dtype=np.float64)
        self.offsets = np.concatenate([[0], np.cumsum(seg.lengths)[:-1]]).astype(np.int64)
        self.s0 = np.ascontiguousarray(starts, dtype=np.float64).copy()
        self.base = np.asarray(theta0, dtype=np.float64).copy()
        self.fitted_at: Array | None = None  # the parameters s0 was last fitted for
        self.fitted_w: Array | None = None  # and the weights
        # The last call's residuals and start columns (``_project``'s ``js_all``): the
        # Jacobian's call at the same point reuses them instead of integrating them again.
        self.res = np.zeros(9 * seg.rows)
        self.js = np.zeros((9 * seg.rows, 9))

    def full(self, x: Array) -> Array:
        """The full parameter vector of the free ones ``x``."""
        th = self.base.copy()
        th[self.free] = x
        return th

    def evaluate(self, x: Array, w: Array, want_jac: bool) -> tuple[Array, Array]:
        """The weighted residuals at the measured entries (and their projected Jacobian)."""
        # least_squares asks the Jacobian where it has just asked the residuals: the starts
        # are fitted already there.
        again = (
            want_jac
            and self.fitted_at is not None
            and self.fitted_w is not None
            and np.array_equal(self.fitted_at, x)
            and np.array_equal(self.fitted_w, w)
        )
        self.fitted_at, self.fitted_w = x.copy(), np.array(w, dtype=np.float64)
        th, n_free, n_res = self.full(x), len(self.free), 9 * self.seg.rows
        h = 1e-6 * (np.abs(th[self.free]) + _scale(self.free, th)) if n_free else np.zeros(0)
        jac = np.empty((n_res, n_free)) if want_jac else np.empty((0, n_free))
        seg = self.seg
        _project(
            th, self.rigid, seg.tau, seg.dt, seg.starts, seg.lengths, self.offsets, self.s0,
            self.meas, w, self.free, h, 0 if again else INNER_ITERATIONS, want_jac, self.res,
            jac, self.js,
        )  # fmt: skip
        return self.res[self.mask], (jac[self.mask] if want_jac else jac)

    def solve(self, x: Array, w: Array, tol: float, max_nfev: int) -> Any:
        """``least_squares`` (trust-region reflective, bounded, exact) from ``x``."""
        from scipy.optimize import least_squares

        def fun(v: Array) -> Array:
            return self.evaluate(v, w, False)[0]

        def jac(v: Array) -> Array:
            return self.evaluate(v, w, True)[1]

        return least_squares(
            fun, x, jac=jac, bounds=(self.lo, self.hi), method="trf", tr_solver="exact",
            x_scale="jac", max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=tol,
        )  # fmt: skip


def refine(
    seg: Segments,
    theta0: Array,
    rigid: Array,
    names: Sequence[str],
    start_states: Array,
    *,
    weights: Array | None = None,
    others: Sequence[Array] = (),
    max_nfev: int = 60,
    coarse: tuple[Segments, Array] | None = None,
) -> Refined:
    """Refine the parameters ``names`` of the full vector ``theta0`` (the rest kept) and the
    segments' ``start_states`` (n_segments, 9) on the measured channels of ``seg``.

    ``others``: full parameter vectors to start from instead where ``theta0``'s runs leave
    the model's range (the parameters not fitted are ``theta0``'s in every case).

    The starts are eliminated by variable projection: ``least_squares`` searches the
    parameters only (a dense Jacobian of their few columns, solved exactly), and for each
    candidate every segment's start is fitted first. Each channel's residuals are divided by
    its noise: estimated from the residuals of a first solve (then relaxed to the estimate's
    own), or ``weights`` (9,) where given
    (then one solve; with no ``names``, only the starts are fitted: a held-back part
    replayed with the fitted parameters).

    Raises
    ------
    IdentificationError
        The start's runs leave the model's range, or the information matrix is singular (a
        parameter the log does not excite).
    """
    pb = _Projected(seg, theta0, rigid, names, start_states)
    n_free, mask = len(pb.free), pb.mask
    if weights is None:
        w = _first_sigmas(pb.meas, np.isfinite(pb.meas))
    else:
        w = np.asarray(weights, dtype=np.float64)
    for c in (theta0, *others):
        x = np.clip(np.asarray(c, dtype=np.float64)[pb.free], pb.lo, pb.hi)
        r0 = pb.evaluate(x, w, False)[0]
        if np.isfinite(r0).all() and np.abs(r0).max() * w.min() < 1e5:
            break
    else:
        raise IdentificationError(
            "the start vehicle's simulated runs leave the model's range: check the start file"
        )
    n_fev, converged, message = 0, True, "starts fitted"
    if n_free and weights is None and coarse is not None:
        # To the basin on shorter segments first (``coarse``: the same rows, each with its
        # own start): an open-loop run of a model far off drifts less over a short span,
        # so the problem is nearer linear there and the search takes long steps, where on
        # the full segments it crawls (up to 50 steps from a biased least-squares start).
        near = _Projected(coarse[0], pb.full(x), rigid, names, coarse[1]).solve(
            x, w, 1e-4, max_nfev
        )
        n_fev += int(near.nfev)
        x = near.x
    if n_free and weights is None:
        first = pb.solve(x, w, 1e-4, max_nfev)  # to the basin: the weights are a guess
        n_fev += int(first.nfev)
        # Each channel's noise from the first solve's residuals, then the weighted solve.
        w = _rms_of(pb.evaluate(first.x, w, False)[0], w, mask)
        x = first.x
    if n_free:
        x, w, nfev, converged, message = _relaxed(pb, x, w, weights is None, max_nfev)
        n_fev += nfev
    r, j = pb.evaluate(x, w, bool(n_free))
    d = np.full(len(mask), np.nan)
    d[mask] = r
    d = d.reshape(-1, 9) * w  # back in each channel's unit
    share = np.array([_channel_share(d[:, c], np.isfinite(d[:, c])) for c in range(9)])
    cov = np.zeros((0, 0))
    if n_free:
        # Each channel's rows divided by the root of its effective-sample share (Bartlett).
        row_share = np.repeat(share[None, :], seg.rows, 0).reshape(-1)[mask]
        cov = _parameter_covariance(j / np.sqrt(row_share)[:, None])
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    dd = np.where(se > 0, se, 1.0)
    return Refined(
        theta=pb.full(x),
        names=tuple(names),
        std_errors=se,
        correlation=cov / np.outer(dd, dd),
        covariance=cov,
        sigma=w,
        rms=_rms_of(r, w, mask),
        starts=pb.s0.copy(),
        converged=converged,
        message=message,
        iterations=n_fev,
        residuals=d,
    )


def _relaxed(
    pb: _Projected, x: Array, w: Array, relax: bool, max_nfev: int
) -> tuple[Array, Array, int, bool, str]:
    """The weighted solve from ``x``; with ``relax``, solved again with each channel's noise
    of the estimate's residuals until none moves by ``RELAXED`` (the relaxation of
    Jategaonkar's output-error method). Why: where the first solve stopped far from the
    answer its residuals overstate the noise (by up to 6 times on a 5-minute log,
    2026-12-25), and the standard errors, which take the weights for the noise, with it.
    Returns the parameters, the weights, the evaluations, whether it converged and why."""
    n_fev, converged, message = 0, True, ""
    for _ in range(RELAXATIONS):
        res = pb.solve(x, w, TOL, max_nfev)
        n_fev += int(res.nfev)
        x, converged, message = res.x, bool(res.status > 0), str(res.message)
        if not relax:
            break
        w_new = _rms_of(pb.evaluate(x, w, False)[0], w, pb.mask)
        settled = bool(np.all(np.abs(w_new / w - 1.0) < RELAXED))
        w = w_new
        if settled:
            break
    return x, w, n_fev, converged, message


def _rms_of(r: Array, w: Array, mask: NDArray[np.bool_]) -> Array:
    """Each channel's residual RMS in its unit, from the weighted residuals ``r`` at the
    measured entries ``mask`` of the (rows, 9) grid; 1 where a channel has none."""
    d = np.full(len(mask), np.nan)
    d[mask] = r
    d = d.reshape(-1, 9) * w
    out = np.ones(9)
    for c in range(9):
        x = d[np.isfinite(d[:, c]), c]
        if len(x):
            v = float(np.sqrt(np.mean(x**2)))
            out[c] = v if v > 0 else 1.0
    return out


def _scale(free: NDArray[np.int64], th: Array) -> Array:
    """A typical size of each free parameter, for a difference step where it is 0."""
    group_max = np.zeros(len(free))
    for c, j in enumerate(free):
        lo = (j // 6) * 6 if j < _RES else _RES
        group_max[c] = np.abs(th[lo : lo + 6]).max()
    return np.maximum(1e-3 * group_max, 1e-4)


def _first_sigmas(meas: Array, mask: NDArray[np.bool_]) -> Array:
    """Each channel's noise before any fit: the RMS of its successive differences over
    sqrt(2) (white noise dominates them at a logger's rate), or 1 where it has none."""
    out = np.ones(9)
    for c in range(9):
        x = meas[mask[:, c], c]
        if len(x) > 3:
            dx = np.diff(x)
            if c < 3:
                dx = _wrap(dx)
            s = float(np.sqrt(np.mean(dx**2) / 2.0))
            out[c] = s if s > 0 else 1.0
    return out


def _channel_share(d: Array, m: NDArray[np.bool_]) -> float:
    """n_eff / n of one channel's residuals (Bartlett's, as ``identify.effective_share``)."""
    x = d[m]
    return effective_share(x) if len(x) > 10 else 1.0


def _parameter_covariance(jac: Array) -> Array:
    """(J^T J)^-1 of the projected Jacobian: the parameters' covariance with the segments'
    starts eliminated (variable projection's Jacobian is the Schur complement's root)."""
    try:
        return np.asarray(np.linalg.inv(jac.T @ jac))
    except np.linalg.LinAlgError:
        raise IdentificationError(
            "the log does not excite the fitted parameters (the information matrix is singular)"
        ) from None
