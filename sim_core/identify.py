"""A vehicle's hydrodynamic parameters from a log of its motion and the wrench it was given:
inverse-dynamics least squares with the parameters' standard errors (Fossen 2021, ch. 8).

The model of ``sim_core.vehicle`` (the body origin at the centre of gravity),

    M nu_dot + C(nu) nu + D(nu) nu + g(eta2) = tau,   M = M_RB + M_A,

is linear in the parameters a vehicle file gives for its water: the added mass M_A (its
SNAME derivatives X_udot .. N_rdot, which enter M and C), the linear and quadratic damping
(X_u .. N_r, X_uu .. N_rr) and the restoring terms (the net weight W - B and the buoyancy's
moments B x_b, B y_b, B z_b). With the rigid body (m, I) known,

    tau - M_RB nu_dot - C_RB(nu) nu = Phi(nu, nu_dot, eta2) theta,

one row block of six per sample. ``regressor`` builds Phi; ``fit`` smooths the logged
velocities (Savitzky-Golay, ``scipy.signal.savgol_filter``) and meets the model on each step,
the wrench held over it, at its middle (the velocities' mean and difference), solves for
the chosen parameters (the others kept as given) by weighted least squares, each axis weighted
by its own residual variance, and gives each parameter's standard error, inflated by the
residuals' autocorrelation (smoothed samples are not independent: Bartlett's effective number
of samples per axis), their correlations, and whether each was excited enough to be identified.

This module is the first part of identification (issue #41): the log's reader, the
output-error refinement, the excitation plan and the service's job build on it. Measured
(2026-12-24): on a noise-free 120 s multisine log it recovers the 22 parameters to 1 % of
each (or of a thousandth of the largest, where one is 0). With a DVL's and a gyro's white
noise on the velocities (0.01 m/s, 0.005 rad/s) the regressors' errors bias it: 16-17 of 22
parameters within 3 standard errors at a 0.3 s window, fewer with wider windows, whose
smoothing bends the 1 Hz tones. Least squares on noisy regressors is biased, so its result
is the start of the output-error fit, not a result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ModelInputError
from sim_core.vehicle import (
    _ADDED,
    _LINEAR,
    _QUADRATIC,
    IDENTIFIABLE,
    RESTORING,
    VehicleParams,
)

Array = NDArray[np.float64]

#: Every parameter ``fit`` can identify, in the order of ``regressor``'s columns.
PARAMETERS: tuple[str, ...] = IDENTIFIABLE
#: A parameter is reported identified when its standard error is below this share of its
#: value and its variance inflation (collinearity with the others) below ``MAX_VIF``.
MAX_RELATIVE_SE = 0.5
MAX_VIF = 1e3


class IdentificationError(ModelInputError):
    """The log or the settings cannot give a fit; the message says why, in one line."""


def parameter_values(p: VehicleParams) -> dict[str, float]:
    """The identifiable parameters of a vehicle file, by name (``PARAMETERS``)."""
    out = dict(zip(_ADDED, p.added_mass, strict=True))
    out.update(zip(_LINEAR, p.linear_damping, strict=True))
    out.update(zip(_QUADRATIC, p.quadratic_damping, strict=True))
    b = p.buoyancy
    out.update(
        zip(RESTORING, (p.weight - b, b * p.r_b[0], b * p.r_b[1], b * p.r_b[2]), strict=True)
    )
    return out


def regressor(nu: Array, nudot: Array, eta2: Array) -> Array:
    """Phi: (N, 6, len(PARAMETERS)), the wrench each parameter adds per unit, at each sample
    of body velocities ``nu`` (N, 6), their derivatives ``nudot`` (N, 6) and the attitude
    ``eta2`` (N, 3: phi, theta, psi)."""
    n = len(nu)
    phi = np.zeros((n, 6, len(PARAMETERS)))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1.0
        # M_ii = rigid_i - X_idot: the added mass's share of M nu_dot + C(M) nu (C is linear
        # in M), with the sign of the SNAME derivative.
        phi[:, :, i] = -(nudot * e + coriolis_force(e, nu))
        phi[:, i, 6 + i] = -nu[:, i]  # D nu = -(X_u + X_uu |u|) u
        phi[:, i, 12 + i] = -np.abs(nu[:, i]) * nu[:, i]
    sph, cph = np.sin(eta2[:, 0]), np.cos(eta2[:, 0])
    sth, cth = np.sin(eta2[:, 1]), np.cos(eta2[:, 1])
    r = 18
    phi[:, 0, r], phi[:, 1, r], phi[:, 2, r] = sth, -cth * sph, -cth * cph
    phi[:, 4, r + 1], phi[:, 5, r + 1] = -cth * cph, cth * sph
    phi[:, 3, r + 2], phi[:, 5, r + 2] = cth * cph, sth
    phi[:, 3, r + 3], phi[:, 4, r + 3] = -cth * sph, -sth
    return phi


def coriolis_force(mass: Array, nu: Array) -> Array:
    """C(M, nu) nu for a diagonal M = diag(``mass``) (6,), at each row of ``nu`` (N, 6):
    ``sim_core.vehicle.coriolis_matrix`` times nu, written out so that it runs on all rows
    at once (the log's 30,000 rows took 3 s one by one)."""
    m1, m2, m3, i1, i2, i3 = mass
    u, v, w, p, q, r = nu.T
    return np.column_stack(
        (
            m3 * w * q - m2 * v * r,
            -m3 * w * p + m1 * u * r,
            m2 * v * p - m1 * u * q,
            (m3 - m2) * w * v + (i3 - i2) * r * q,
            (m1 - m3) * u * w + (i1 - i3) * p * r,
            (m2 - m1) * u * v + (i2 - i1) * p * q,
        )
    )


def rigid_body_wrench(p: VehicleParams, nu: Array, nudot: Array) -> Array:
    """M_RB nu_dot + C_RB(nu) nu, (N, 6): the part of the wrench the rigid body takes."""
    rigid = np.array([p.m, p.m, p.m, *p.inertia])
    return np.asarray(nudot * rigid + coriolis_force(rigid, nu))


@dataclass(frozen=True)
class Fit:
    """What ``fit`` found: each fitted parameter's value, standard error and whether it was
    identified; their correlation matrix; the fit's NRMSE per axis on the samples it used."""

    names: tuple[str, ...]
    values: tuple[float, ...]
    std_errors: tuple[float, ...]
    identified: tuple[bool, ...]
    correlation: Array
    nrmse: tuple[float, ...]
    samples: int
    #: Each fitted parameter's share of the wrench per unit of it: the largest over the axes
    #: of its regressor column's RMS over the axis's wrench RMS. A standard error times it is
    #: how much of an axis's force the parameter's uncertainty moves (unit-free).
    influence: tuple[float, ...] = ()

    def interval(self, name: str, k: float = 3.0) -> tuple[float, float]:
        """``value -/+ k`` standard errors of a fitted parameter."""
        i = self.names.index(name)
        return (self.values[i] - k * self.std_errors[i], self.values[i] + k * self.std_errors[i])


def smoothed(x: Array, dt: float, window_s: float) -> Array:
    """A Savitzky-Golay smoothing (cubic, ``window_s`` long) of each column."""
    from scipy.signal import savgol_filter

    w = max(5, round(window_s / dt) | 1)
    if w >= len(x):
        raise IdentificationError(
            f"the log is too short for the smoothing window: {len(x)} samples, {w} needed"
        )
    return np.asarray(savgol_filter(x, w, 3, axis=0))


def effective_share(res: Array) -> float:
    """n_eff / n of a residual series (Bartlett: 1 / (1 + 2 sum rho_k) over the lags until
    the autocorrelation first falls below zero), in (0, 1]."""
    r = res - res.mean()
    var = float(r @ r)
    if var == 0.0:
        return 1.0
    s = 0.0
    for lag in range(1, min(len(r) // 4, 2000)):
        rho = float(r[:-lag] @ r[lag:]) / var
        if rho <= 0.0:
            break
        s += rho
    return 1.0 / (1.0 + 2.0 * s)


def _solve(a: Array, y: Array) -> tuple[Array, Array, Array, Array]:
    """theta, its covariance, the information matrix and the residuals of y = a theta, with
    ``a`` (N, 6, p) and ``y`` (N, 6).

    Raises
    ------
    IdentificationError
        The information matrix is singular (a parameter the log does not excite).
    """
    n, p = a.shape[0], a.shape[2]
    # Two passes (feasible generalized least squares): ordinary least squares for each axis's
    # residual variance and autocorrelation, then each axis weighted by its information per
    # sample, share / variance (forces and moments differ in unit and in noise, and smoothed
    # samples are not independent: ``share`` is the effective number of samples per sample).
    theta = np.linalg.lstsq(a.reshape(6 * n, p), y.reshape(6 * n), rcond=None)[0]
    res = y - a @ theta
    weight = np.zeros(6)
    for i in range(6):
        var = float((res[:, i] ** 2).sum() / max(n - p / 6.0, 1.0))
        weight[i] = effective_share(res[:, i]) / var if var > 0.0 else 0.0
    root = np.sqrt(weight)
    wa, wy = (a * root[None, :, None]).reshape(6 * n, p), (y * root).reshape(6 * n)
    theta = np.linalg.lstsq(wa, wy, rcond=None)[0]
    res = y - a @ theta
    info = wa.T @ wa
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        raise IdentificationError(
            "the log does not excite the fitted parameters (the information matrix is "
            "singular): fly the excitation on every axis, or fit fewer parameters"
        ) from None
    return np.asarray(theta, dtype=np.float64), np.asarray(cov, dtype=np.float64), info, res


def fit(
    t: Array,
    eta: Array,
    nu: Array,
    tau: Array,
    start: VehicleParams,
    names: Sequence[str] = PARAMETERS,
    *,
    window_s: float = 0.1,
) -> Fit:
    """Identify the parameters ``names`` (the rest kept as ``start`` gives them) from a log:
    times ``t`` (N,), pose ``eta`` (N, 6: x y z phi theta psi), body velocities ``nu`` (N,
    6: u v w p q r) and the applied wrench ``tau`` (N, 6), at a constant step.

    Raises
    ------
    IdentificationError
        Unknown parameter names, a log that is not finite or not at a constant step, too short.
    """
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise IdentificationError(
            f"unknown parameter(s) {', '.join(unknown) or '(none given)'} "
            f"(known: {', '.join(PARAMETERS)})"
        )
    t, eta, nu, tau = (np.asarray(a, dtype=np.float64) for a in (t, eta, nu, tau))
    if not all(np.isfinite(a).all() for a in (t, eta, nu, tau)):
        raise IdentificationError("the log holds NaN or infinite values")
    steps = np.diff(t)
    if len(t) < 3 or not (steps > 0).all():
        raise IdentificationError("time must increase from sample to sample")
    dt = float(np.median(steps))
    if np.abs(steps - dt).max() > 1e-6 * max(dt, 1.0) + 1e-9:
        raise IdentificationError(f"the log's step is not constant (median {dt:g} s): resample it")
    # The wrench of row k holds until row k + 1 (as the simulator's logs, and a thruster's
    # command held over a control period): the model is met on each interval, at its middle,
    # with the smoothed velocities' mean and difference over it.
    # Ten samples a fitted parameter at least, beside the smoothing window's two ends.
    need = 2 * (max(5, round(window_s / dt) | 1)) + 10 * len(names)
    if len(t) < need:
        raise IdentificationError(f"the log is too short: {len(t)} samples, {need} needed")
    nu_s = smoothed(nu, dt, window_s)
    # The samples near the ends, where the smoothing window is cut, are left out.
    edge = max(5, round(window_s / dt) | 1) // 2 + 1
    keep = slice(edge, len(t) - edge - 1)
    nxt = slice(edge + 1, len(t) - edge)
    nudot = (nu_s[nxt] - nu_s[keep]) / dt
    eta2 = 0.5 * (eta[keep, 3:6] + eta[nxt, 3:6])
    nu_s, tau_k = 0.5 * (nu_s[keep] + nu_s[nxt]), tau[keep]
    phi = regressor(nu_s, nudot, eta2)
    cols = [PARAMETERS.index(n) for n in names]
    fixed = [j for j in range(len(PARAMETERS)) if j not in cols]
    given = np.array([parameter_values(start)[PARAMETERS[j]] for j in fixed])
    y = tau_k - rigid_body_wrench(start, nu_s, nudot)
    if fixed:
        y = y - phi[:, :, fixed] @ given
    a = phi[:, :, cols]
    theta, cov, info, res = _solve(a, y)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = np.where(se > 0, se, 1.0)
    corr = cov / np.outer(d, d)
    vif = np.diag(info) * np.diag(cov)
    ok = tuple(
        bool(math.isfinite(s) and s < MAX_RELATIVE_SE * abs(v) and f < MAX_VIF)
        for s, v, f in zip(se, theta, vif, strict=True)
    )
    wrench = np.sqrt((tau_k**2).mean(axis=0))
    col = np.sqrt((a**2).mean(axis=0))  # (6, p): each column's RMS on each axis
    influence = tuple(
        float(np.max(np.where(wrench > 0, col[:, j] / np.where(wrench > 0, wrench, 1.0), 0.0)))
        for j in range(a.shape[2])
    )
    spread = tau_k.std(axis=0)
    nrmse = tuple(
        float(np.sqrt((res[:, i] ** 2).mean()) / spread[i]) if spread[i] > 0 else math.nan
        for i in range(6)
    )
    return Fit(
        names=tuple(names),
        values=tuple(float(v) for v in theta),
        std_errors=tuple(float(s) for s in se),
        identified=ok,
        correlation=corr,
        nrmse=nrmse,
        samples=len(y),
        influence=influence,
    )


__all__ = [
    "MAX_RELATIVE_SE",
    "MAX_VIF",
    "PARAMETERS",
    "RESTORING",
    "Fit",
    "IdentificationError",
    "fit",
    "parameter_values",
    "regressor",
    "rigid_body_wrench",
]
