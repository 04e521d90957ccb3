"""Performance figures of one closed-loop run: the paper's Tables 1-2 and what tuning needs.

All errors are reference minus state (e = z - x, eq. 13), angles wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core.vehicle import AXES

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Metrics:
    """Figures of merit of one run.

    Attributes
    ----------
    window : (float, float)
        Steady-state window [t0, t1] in s.
    max_error : dict
        Maximum |e| over the window per axis x, y, z (m), phi, theta, psi (rad);
        NaN when the run ended (diverged) before the window.
    max_error_pct : dict
        max_error of x, y, z in % of the vehicle's length, width and height (Tables 1-2).
    iae : dict
        Integral of |e| over the whole run per position axis x, y, z, m s.
    iae_position : float
        Sum of the three position IAEs, m s.
    energy : float
        Control energy, integral of tau^T tau of the applied tau, N^2 s (mixed units).
    peak_tau : tuple of 6 floats
        Peak |tau| per axis of the applied tau (N, N m).
    saturated_fraction : float
        Fraction of steps in which the commanded tau exceeded a thruster limit on some axis
        (those steps were clipped when saturation is on); with thrusters, the fraction of
        steps with some thruster's demand at its limit (``saturation_counts`` says which).
    tau_variation : tuple of 6 floats
        Total variation per second of the command the controller sends, per axis:
        sum_k |s[k+1] - s[k]| / T, with s the command clipped to the limits when saturation is
        on (N/s, N m/s). Chattering between the thruster limits shows here.
    tau_applied_variation : tuple of 6 floats
        The same of the applied tau (after the delay and the thrusters' lag).
    saturated_axes : tuple of 6 floats
        Per axis, the fraction of steps whose command exceeded that axis's limit.
    estimation_error : dict or None
        What the controller was given against the true state over the window, per group
        (pos m, vel m/s, ang rad, rate rad/s): ``{"rms": ..., "max": ...}``; None when it
        was given the true state.
    saturation_counts : str
        What ``saturated_fraction`` counts: ``axes`` (the command's, against ``tau_max``) or
        ``thrusters``.
    thrusters : dict or None
        With thrusters (:func:`thruster_metrics`): their names, per thruster the fraction of
        steps at its limit and the peak thrust (N), and per axis the wrench error, the RMS of
        the command sent less the wrench the allocation's demands give (N, N m).
    """

    window: tuple[float, float]
    max_error: dict[str, float]
    max_error_pct: dict[str, float]
    iae: dict[str, float]
    iae_position: float
    energy: float
    peak_tau: tuple[float, ...]
    saturated_fraction: float
    tau_variation: tuple[float, ...] = (0.0,) * 6
    tau_applied_variation: tuple[float, ...] = (0.0,) * 6
    saturated_axes: tuple[float, ...] = (0.0,) * 6
    estimation_error: dict[str, dict[str, float]] | None = None
    saturation_counts: str = "axes"
    thrusters: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form for JSON, with NaN turned into None."""
        out: dict[str, Any] = json_safe(asdict(self))
        return out


def json_safe(obj: Any) -> Any:
    """Replace NaN and infinities by None, recursively (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def tracking_error(x: Array, z: Array) -> Array:
    """e = z - x for the six positions/angles, angles wrapped to (-pi, pi], (N, 6)."""
    e = z[:, 0::2] - x[:, 0::2]
    e[:, 3:] = np.angle(np.exp(1j * e[:, 3:]))
    return np.asarray(e)


def compute_metrics(
    t: Array,
    x: Array,
    z: Array,
    tau: Array,
    tau_cmd: Array,
    *,
    dt: float,
    window: tuple[float, float],
    tau_max: Array,
    size: tuple[float, float, float],
    saturation: bool = True,
    x_est: Array | None = None,
    ahead: int = 0,
) -> Metrics:
    """Metrics of a run from its sampled trajectory.

    Parameters
    ----------
    t : (N+1,) ndarray
        Sample times.
    x, z : (N+1, 12) ndarray
        State and reference at the sample times.
    tau, tau_cmd : (N+1, 6) ndarray
        Applied and commanded control at each sample; sample k is held over [t_k, t_k+1),
        so the last sample enters the peaks but not the integrals.
    dt : float
        Step, s.
    window : (float, float)
        Steady-state window.
    tau_max : (6,) ndarray
        Thruster limits.
    size : (3,) tuple
        Vehicle length, width, height in m.
    saturation : bool
        Whether the sent command is clipped to ``tau_max`` (for ``tau_variation``).
    x_est : (N+1, 12) ndarray, optional
        What the controller was given (for ``estimation_error``).
    ahead : int
        Steps ahead ``x_est[k]`` was predicted to (the filter's prediction over the delay):
        it is compared with ``x[k + ahead]``.
    """
    e = tracking_error(x, z)
    # A half-step tolerance so that a window edge on the grid includes that sample.
    tol = 0.5 * dt
    in_win = (t >= window[0] - tol) & (t <= window[1] + tol)
    reached = t.size > 0 and t[-1] >= window[1] - tol
    if reached and np.any(in_win):
        max_abs = np.max(np.abs(e[in_win]), axis=0)
    else:
        max_abs = np.full(6, np.nan)
    max_error = {ax: float(v) for ax, v in zip(AXES, max_abs, strict=True)}
    pct = {ax: float(100.0 * max_abs[i] / size[i]) for i, ax in enumerate(AXES[:3])}
    held = slice(0, max(t.size - 1, 0))
    iae_axes = np.sum(np.abs(e[held, :3]), axis=0) * dt
    energy = float(np.sum(tau[held] ** 2) * dt)
    peak = np.max(np.abs(tau), axis=0) if tau.size else np.zeros(6)
    over_axes = np.abs(tau_cmd[held]) > tau_max
    over = np.any(over_axes, axis=1)
    sat_frac = float(np.mean(over)) if over.size else 0.0
    sat_axes = tuple(float(v) for v in np.mean(over_axes, axis=0)) if over.size else (0.0,) * 6
    sent = np.clip(tau_cmd, -tau_max, tau_max) if saturation else tau_cmd
    span = float(t[-1] - t[0]) if t.size > 1 else 0.0
    variation = _variation(sent, span)
    applied_variation = _variation(tau, span)
    return Metrics(
        window=(float(window[0]), float(window[1])),
        max_error=max_error,
        max_error_pct=pct,
        iae={ax: float(v) for ax, v in zip(AXES[:3], iae_axes, strict=True)},
        iae_position=float(np.sum(iae_axes)),
        energy=energy,
        peak_tau=tuple(float(v) for v in peak),
        saturated_fraction=sat_frac,
        tau_variation=variation,
        tau_applied_variation=applied_variation,
        saturated_axes=sat_axes,
        estimation_error=_estimation_error(x, x_est, in_win if reached else None, ahead),
    )


def thruster_metrics(
    thrust: Array,
    demand: Array,
    lo: Array,
    hi: Array,
    names: tuple[str, ...],
    sent: Array,
    B: Array,
    delay: int,
) -> dict[str, Any]:
    """The thrusters' figures of a run: per thruster the fraction of steps whose demand was
    at its limit (the allocation held it there) and the peak |thrust| (N); the fraction with
    any at its limit; per axis the wrench error, the RMS of the command sent at step
    k - ``delay`` less the wrench ``B`` times the demands at step k."""
    held = slice(0, max(thrust.shape[0] - 1, 0))
    d = demand[held]
    at = (d >= hi * (1.0 - 1e-9)) | (d <= lo * (1.0 - 1e-9))
    wrench = demand[delay:] @ B.T
    err = sent[: wrench.shape[0]] - wrench if wrench.size else np.zeros((0, 6))
    rms = np.sqrt(np.mean(err**2, axis=0)) if err.size else np.zeros(6)
    zeros = [0.0] * len(names)
    return {
        "names": list(names),
        "saturated_fraction": float(np.mean(np.any(at, axis=1))) if at.size else 0.0,
        "saturated": [float(v) for v in np.mean(at, axis=0)] if at.size else zeros,
        "peak": [float(v) for v in np.max(np.abs(thrust), axis=0)] if thrust.size else zeros,
        "wrench_error": [float(v) for v in rms],
    }


#: The state entries of each sensor group (x = [x, xdot, y, ydot, ..., psidot]).
_GROUPS = {"pos": [0, 2, 4], "vel": [1, 3, 5], "ang": [6, 8, 10], "rate": [7, 9, 11]}


def _estimation_error(
    x: Array, x_est: Array | None, in_win: NDArray[np.bool_] | None, ahead: int = 0
) -> dict[str, dict[str, float]] | None:
    """RMS and max of x_est[k] - x[k + ahead] per group over the window (None without an
    estimate, or one equal to the state); the last ``ahead`` steps have nothing to compare."""
    if x_est is None or in_win is None:
        return None
    n = x.shape[0] - ahead
    win = in_win[:n]
    if n <= 0 or not np.any(win):
        return None
    d = x_est[:n][win] - x[ahead:][win]
    if not np.any(d):
        return None
    out = {}
    for g, idx in _GROUPS.items():
        e = np.abs(d[:, idx])
        out[g] = {"rms": float(np.sqrt(np.mean(e**2))), "max": float(np.max(e))}
    return out


def _variation(tau: Array, span: float) -> tuple[float, ...]:
    """Total variation per second of each column (zeros for a run of one sample)."""
    if span <= 0.0 or tau.shape[0] < 2:
        return (0.0,) * 6
    return tuple(float(v) for v in np.sum(np.abs(np.diff(tau, axis=0)), axis=0) / span)
