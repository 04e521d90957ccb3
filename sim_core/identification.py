"""A vehicle identified from its own log: the parameters with their covariance, the fit on a
held-back part of the log, and the vehicle file that carries both (issue #41).

The path (``identify_vehicle``): the log's streams filled to every row and smoothed for a
start (inverse-dynamics least squares, ``sim_core.identify.fit``), then the output-error
refinement (``sim_core.output_error.refine``) on the first part of the log; the last part
(``hold_out``) is replayed with the fitted parameters to say how well the model reproduces
motion it was not fitted to. The parameters not fitted stay as the start vehicle gives them;
so do the rigid body (mass, inertia: weigh and measure them) and the thrusters.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core import output_error as oe
from sim_core.identify import (
    PARAMETERS,
    RESTORING,
    IdentificationError,
    fit,
    parameter_values,
    smoothed,
)
from sim_core.idlog import MEASURED, UNITS, Actuators, Log, check_box, with_applied
from sim_core.names import DOF
from sim_core.vehicle import _ADDED, _LINEAR, _QUADRATIC, Uncertainty, VehicleParams

Array = NDArray[np.float64]

#: Each degree of freedom's parameters and the channel whose motion excites them.
AXIS_PARAMETERS: dict[str, tuple[tuple[str, ...], str]] = {
    axis: ((_ADDED[i], _LINEAR[i], _QUADRATIC[i]), MEASURED[3 + i]) for i, axis in enumerate(DOF)
}
#: An axis whose velocity varies by less than this (m/s or rad/s, std) was not moved.
EXCITED_FLOOR = 1e-3
SEGMENT_S = 10.0
#: The first search's segments (``output_error.refine``'s ``coarse``), s.
COARSE_SEGMENT_S = 2.5
#: Most samples of each channel the report's held-back trace keeps (the fit page's plots).
TRACE_POINTS = 600
SMOOTHING_S = 0.3
METHOD = (
    "sdre-tune identify: inverse-dynamics least squares, then output error on 10 s segments "
    "(scipy.optimize.least_squares), each channel weighted by its noise"
)


#: ``--fit`` groups: a name for each table of the vehicle file an identification fits.
FIT_GROUPS = {
    "added_mass": (0, 6),
    "linear_damping": (6, 12),
    "quadratic_damping": (12, 18),
    "restoring": (18, 22),
}


def fit_names(spec: str) -> tuple[str, ...]:
    """The parameters ``--fit`` names: ``all``, or a comma list of groups (``FIT_GROUPS``)
    and parameter names (``X_u``, ``W_minus_B``, ...)."""
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if item == "all":
            out += PARAMETERS
        elif item in FIT_GROUPS:
            lo, hi = FIT_GROUPS[item]
            out += PARAMETERS[lo:hi]
        elif item in PARAMETERS:
            out.append(item)
        else:
            raise IdentificationError(
                f"--fit: unknown {item!r} (all, {', '.join(FIT_GROUPS)}, or names such as X_u)"
            )
    return tuple(n for n in PARAMETERS if n in out)


@dataclass(frozen=True)
class Identified:
    """What ``identify_vehicle`` found."""

    vehicle: VehicleParams
    names: tuple[str, ...]
    values: tuple[float, ...]
    std_errors: tuple[float, ...]
    covariance: Array
    correlation: Array
    #: Parameters whose standard error is under half their size (the rest: a warning).
    identified: tuple[bool, ...]
    start_values: tuple[float, ...]
    least_squares: tuple[float, ...]
    #: Each channel's noise as the fit estimated it, and its RMS and NRMSE on the held-back
    #: part (NaN where the channel was not logged).
    sigma: tuple[float, ...]
    held_out_rms: tuple[float, ...]
    held_out_nrmse: tuple[float, ...]
    #: Per channel, the held-back part's logged samples and the identified model's run at
    #: them (``t``, ``logged``, ``simulated``; thinned to ``TRACE_POINTS``).
    held_out_trace: dict[str, Any]
    converged: bool
    message: str
    evaluations: int
    fitted_seconds: float
    held_out_seconds: float
    warnings: tuple[str, ...]

    def report(self) -> dict[str, Any]:
        """The fit report (``identify --report``, the REST job's result): plain data."""
        return {
            "vehicle": self.vehicle.name,
            "parameters": [
                {
                    "name": n,
                    "value": v,
                    "std_error": s,
                    "interval_95": [v - 1.96 * s, v + 1.96 * s],
                    "start": s0,
                    "least_squares": ls,
                    "identified": ok,
                }
                for n, v, s, s0, ls, ok in zip(
                    self.names,
                    self.values,
                    self.std_errors,
                    self.start_values,
                    self.least_squares,
                    self.identified,
                    strict=True,
                )
            ],
            "correlation": _finite(self.correlation.tolist()),
            "channels": [
                {
                    "name": c,
                    "unit": UNITS[c],
                    "noise": _num(s),
                    "held_out_rms": _num(r),
                    "held_out_nrmse": _num(e),
                    "held_out_rms_over_noise": _num(r / s) if math.isfinite(r) else None,
                }
                for c, s, r, e in zip(
                    MEASURED, self.sigma, self.held_out_rms, self.held_out_nrmse, strict=True
                )
            ],
            "held_out_trace": self.held_out_trace,
            "converged": self.converged,
            "solver": self.message,
            "evaluations": self.evaluations,
            "fitted_seconds": self.fitted_seconds,
            "held_out_seconds": self.held_out_seconds,
            "warnings": list(self.warnings),
        }


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _finite(rows: list[list[float]]) -> list[list[float | None]]:
    return [[_num(v) for v in r] for r in rows]


def _filled(log: Log) -> Array:
    """Every measured channel at every row: linear between its samples (held at the ends),
    NaN where a channel has none."""
    out = np.full_like(log.measured, np.nan)
    for c in range(len(MEASURED)):
        have = np.isfinite(log.measured[:, c])
        if have.sum() >= 2:
            x = log.measured[have, c]
            if c == 2:
                x = np.unwrap(x)  # psi across +-pi
            out[:, c] = np.interp(log.t, log.t[have], x)
    return out


def check_excited(log: Log, names: Sequence[str]) -> None:
    """Refuse a fit of an axis whose motion the log does not show (one line, named): its
    velocity logged at too few rows, or varying by less than ``EXCITED_FLOOR``."""
    for axis, (params, channel) in AXIS_PARAMETERS.items():
        if not any(p in names for p in params):
            continue
        c = MEASURED.index(channel)
        x = log.measured[np.isfinite(log.measured[:, c]), c]
        fix = (
            f"fly the plan's {axis} part (identify --plan) or fit without "
            f"{', '.join(params)} (--fit)"
        )
        if len(x) < 10:
            raise IdentificationError(
                f"{axis} not excited: the log has no {channel} samples; {fix}"
            )
        spread = float(np.std(x))
        if spread < EXCITED_FLOOR:
            raise IdentificationError(
                f"{axis} not excited: {channel} varies by {spread:.2g} {UNITS[channel]} (std), "
                f"under {EXCITED_FLOOR:g}; {fix}"
            )


def _check_informed(ls: Any, names: Sequence[str]) -> None:
    """Refuse a fit of an axis none of whose parameters the least-squares start pins down:
    each one's standard error both over its size and moving more than a tenth of the axis's
    force (the log moved the axis, but not enough to tell its parameters)."""
    for axis, (params, _) in AXIS_PARAMETERS.items():
        fitted = [p for p in params if p in names]
        if not fitted:
            continue
        idx = [ls.names.index(p) for p in fitted]
        loose = [
            ls.std_errors[i] > abs(ls.values[i]) and ls.std_errors[i] * ls.influence[i] > 0.1
            for i in idx
        ]
        if all(loose):
            shown = ", ".join(
                f"{ls.names[i]} +-{100 * ls.std_errors[i] * ls.influence[i]:.0f} %" for i in idx
            )
            raise IdentificationError(
                f"{axis} not excited: the log leaves {shown} of the {axis} force to its "
                f"parameters' uncertainty; fly the plan's {axis} part (identify --plan) or fit "
                "without them (--fit)"
            )


def _rigid(p: VehicleParams) -> Array:
    return np.array([p.m, p.m, p.m, *p.inertia], dtype=np.float64)


def with_parameters(p: VehicleParams, values: dict[str, float]) -> VehicleParams:
    """``p`` with the identifiable parameters ``values`` (``PARAMETERS`` names) replaced; the
    restoring terms map back to the file's buoyancy and centre of buoyancy (W stays m g)."""
    full = parameter_values(p)
    full.update(values)
    buoyancy = p.weight - full["W_minus_B"]
    if not buoyancy > 0:
        raise IdentificationError(f"the fit gives a buoyancy of {buoyancy:g} N: not a vehicle")
    return dataclasses.replace(
        p,
        added_mass=tuple(full[n] for n in _ADDED),
        linear_damping=tuple(full[n] for n in _LINEAR),
        quadratic_damping=tuple(full[n] for n in _QUADRATIC),
        buoyancy=buoyancy,
        r_b=tuple(full[n] / buoyancy for n in RESTORING[1:]),  # type: ignore[arg-type]
    )


def _least_squares_start(
    part: Log, start: VehicleParams, names: Sequence[str]
) -> tuple[Any, Array, Array]:
    """Inverse-dynamics least squares on the smoothed, filled streams: its fit, the full
    parameter vector it gives (the rest the start's) and the smoothed 9-state of every row
    (where the output-error segments start)."""
    filled = _filled(part)
    lacking = [c for c, col in zip(MEASURED, filled.T, strict=True) if np.isnan(col).all()]
    if lacking:
        raise IdentificationError(
            f"the log has no samples of {', '.join(lacking)}: every fitted axis needs its "
            "attitude, velocities and rates"
        )
    att = smoothed(filled[:, :3], part.dt, SMOOTHING_S)
    nu = smoothed(filled[:, 3:], part.dt, SMOOTHING_S)
    eta = np.column_stack([np.zeros((len(att), 3)), att])
    ls = fit(part.t, eta, nu, part.tau, start, names, window_s=SMOOTHING_S)
    _check_informed(ls, names)
    given = parameter_values(start)
    theta0 = np.array([given[n] for n in PARAMETERS])
    for n, v in zip(ls.names, ls.values, strict=True):
        theta0[PARAMETERS.index(n)] = v
    return ls, theta0, np.column_stack([nu, att])


def identify_vehicle(
    log: Log,
    start: VehicleParams,
    names: Sequence[str] = PARAMETERS,
    *,
    hold_out: float = 0.2,
    name: str | None = None,
    log_name: str = "",
    max_evaluations: int = 60,
    actuators: Actuators | None = None,
) -> Identified:
    """Identify ``names`` from ``log``, the rest of ``start`` kept; the last ``hold_out`` of
    the log is held back for the fit's check. A log of the commands sent (not the applied
    wrench) needs ``actuators``, the model that takes them to the wrench (with the start's
    thrust limits).

    Raises
    ------
    IdentificationError
        Unknown names, a hold-out outside [0.1, 0.5], an axis not excited, a least-squares
        or output-error fit that cannot be made (one line each).
    """
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise IdentificationError(
            f"unknown parameter(s) {', '.join(unknown) or '(none given)'} "
            f"(known: {', '.join(PARAMETERS)})"
        )
    if not 0.1 <= hold_out <= 0.5:
        raise IdentificationError(f"hold_out must be between 0.1 and 0.5, got {hold_out:g}")
    names = tuple(n for n in PARAMETERS if n in names)
    check_box(log, start.thrusters is not None, start.name)
    log = with_applied(log, start.tau_max, actuators)
    cut_at = round(len(log.t) * (1.0 - hold_out))
    fit_part, held = log.part(slice(0, cut_at + 1)), log.part(slice(cut_at, len(log.t)))
    check_excited(fit_part, names)
    ls, theta0, states_of = _least_squares_start(fit_part, start, names)
    given = parameter_values(start)
    rigid = _rigid(start)
    ref = _output_error(fit_part, theta0, states_of, start, names, max_evaluations)
    values = {n: float(ref.theta[PARAMETERS.index(n)]) for n in names}
    vehicle = dataclasses.replace(
        with_parameters(start, values),
        name=name or start.name,
        uncertainty=Uncertainty(
            names=names,
            covariance=tuple(tuple(float(v) for v in r) for r in ref.covariance),
            log=log_name,
            method=METHOD,
        ),
    )
    rms, nrmse, trace = _replay(held, ref.theta, rigid, ref.sigma)
    se = ref.std_errors
    ok = _identified(names, se, values, ls.influence)
    warnings = [
        f"{n} = {v:.4g} +- {s:.2g} (1 SE): not identified by this log (its standard error is "
        "over half its size and moves over 1 % of its axis's force): excite its axis more, "
        "or keep the start's value (--fit without it)"
        for n, v, s, good in zip(names, values.values(), se, ok, strict=True)
        if not good
    ]
    return Identified(
        vehicle=vehicle,
        names=names,
        values=tuple(values.values()),
        std_errors=tuple(float(s) for s in se),
        covariance=ref.covariance,
        correlation=ref.correlation,
        identified=ok,
        start_values=tuple(given[n] for n in names),
        least_squares=tuple(ls.values),
        sigma=tuple(float(s) for s in ref.sigma),
        held_out_rms=tuple(float(v) for v in rms),
        held_out_nrmse=tuple(float(v) for v in nrmse),
        held_out_trace=trace,
        converged=ref.converged,
        message=ref.message,
        evaluations=ref.iterations,
        fitted_seconds=fit_part.seconds,
        held_out_seconds=held.seconds,
        warnings=tuple(warnings),
    )


def _output_error(
    fit_part: Log,
    theta0: Array,
    states_of: Array,
    start: VehicleParams,
    names: Sequence[str],
    max_evaluations: int,
) -> oe.Refined:
    """The output-error fit of ``names`` on the fitted part, from the least-squares start
    ``theta0`` and the smoothed states ``states_of`` (each row's: the segments' starts).

    Raises
    ------
    IdentificationError
        The fit did not converge in ``max_evaluations``.
    """
    given = parameter_values(start)
    rigid = _rigid(start)
    dt = fit_part.dt
    seg = oe.cut(fit_part.measured, fit_part.tau, dt, SEGMENT_S)
    states = states_of[seg.starts]
    # The output-error fit starts from the least-squares estimate (from the start file where
    # that one's runs leave the model's range). In closed loop least squares can be far off
    # (a controller feeds the sensors' noise back into the wrench: estimates off by up to 9
    # times their size on a plan's log); the fit still converges from it to the answer the
    # truth as a start gives, because each segment's start is fitted by Levenberg-Marquardt
    # (a plain Gauss-Newton there stalled the search 30-260 standard errors off).
    file_theta = np.array([given[n] for n in PARAMETERS])
    short = oe.cut(fit_part.measured, fit_part.tau, dt, COARSE_SEGMENT_S)
    ref = oe.refine(
        seg,
        theta0,
        rigid,
        names,
        states,
        others=[file_theta],
        max_nfev=max_evaluations,
        coarse=(short, states_of[short.starts]),
    )
    if not ref.converged:
        raise IdentificationError(
            f"the output-error fit did not converge in {max_evaluations} evaluations "
            f"({ref.message}): give it more (--max-evaluations), a start file nearer the "
            "vehicle, or a longer log"
        )
    return ref


def _identified(
    names: Sequence[str], se: Array, values: dict[str, float], influence: Sequence[float]
) -> tuple[bool, ...]:
    """Whether each fitted parameter is pinned down: its standard error under half its size,
    or (for one near 0: a damping the vehicle hardly has) moving less than 1 % of its axis's
    force (``sim_core.identify.Fit.influence``)."""
    return tuple(
        bool(s < 0.5 * abs(values[n]) or s * f < 0.01)
        for n, s, f in zip(names, se, influence, strict=True)
    )


def _replay(
    held: Log, theta: Array, rigid: Array, sigma: Array
) -> tuple[Array, Array, dict[str, Any]]:
    """The held-back part simulated with ``theta``, each segment from its own fitted start:
    each channel's residual RMS and NRMSE (RMS over the channel's spread), and the logged
    and simulated channels (``_trace``)."""
    filled = _filled(held)
    dt = held.dt
    att = smoothed(filled[:, :3], dt, SMOOTHING_S)
    nu = smoothed(filled[:, 3:], dt, SMOOTHING_S)
    seg = oe.cut(held.measured, held.tau, dt, SEGMENT_S)
    states = np.column_stack([nu, att])[seg.starts]
    rep = oe.refine(seg, theta, rigid, (), states, weights=sigma)
    meas = seg.measured[seg.row_index()]
    spread = np.array(
        [
            np.std(meas[np.isfinite(meas[:, c]), c]) if np.isfinite(meas[:, c]).any() else np.nan
            for c in range(9)
        ]
    )
    have = np.isfinite(meas).any(axis=0)
    rms = np.where(have, rep.rms, np.nan)
    nrmse = np.where(have & (spread > 0), rms / np.where(spread > 0, spread, 1.0), np.nan)
    return rms, nrmse, _trace(held.t[seg.row_index()], meas, meas + rep.residuals)


def _trace(t: Array, logged: Array, simulated: Array) -> dict[str, Any]:
    """Each channel's logged samples and the model's run at them (the held-back part), at
    most ``TRACE_POINTS`` of each (evenly thinned): what the fit page plots. A segment's
    first row is where its next one starts (``output_error.cut``): kept once."""
    out: dict[str, Any] = {}
    for c, name in enumerate(MEASURED):
        rows = np.flatnonzero(np.isfinite(logged[:, c]))
        rows = rows[np.unique(t[rows], return_index=True)[1]]
        if len(rows) > TRACE_POINTS:
            rows = rows[np.linspace(0, len(rows) - 1, TRACE_POINTS).round().astype(int)]
        out[name] = {
            "t": [round(float(v), 3) for v in t[rows]],
            "logged": [float(v) for v in logged[rows, c]],
            "simulated": [float(v) for v in simulated[rows, c]],
        }
    return out
