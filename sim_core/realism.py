"""The closed loop a real vehicle sees: sensors, control delay, thruster dynamics, a plant
that is not the controller's model, and a water current.

Each effect is a field of :class:`sim_core.Scenario`, off by default; this module holds what
they need that is not the scenario itself: the sensor presets and their sources, the noise
draw shared by both engines, the thruster lag coefficients, and the perturbed plant.

Sensors
    The controller and the compensator see ``y[k] = x[k] + b + sigma * w[k]``: the 12-state
    vector (eta and eta-dot in the Earth frame, the controller's own state) plus a constant
    bias ``b`` and Gaussian white noise, one sigma and one bias per group: position (m),
    linear velocity (m/s), angles (rad), angular rates (rad/s; the Euler-angle rates of the
    state). ``w`` is drawn once per run from ``numpy.random.default_rng(noise_seed)``, so the
    same seed gives the same run on both engines.

Delay
    The command computed from the measurement at step k is applied from step k + d,
    d = delay / dt; before the first command arrives the thrusters give nothing.

Thrusters
    A first-order lag between the saturated command ``s[k]`` and the applied force and
    moment, exact at the control period for a command held over the step:
    ``tau[k] = a tau[k-1] + (1 - a) s[k]``, ``a = exp(-dt / T)`` per axis (T = 0: no lag),
    then an optional rate limit ``|tau[k] - tau[k-1]| <= r dt``.

Plant
    The plant may be another parameter file, or the nominal vehicle with named coefficients
    multiplied (``X_udot=1.2,Y_v=0.7,buoyancy=1.01``); the controller and its compensator
    keep the nominal model.

Current
    A constant, irrotational current ``V_c`` in the Earth frame, unknown to the controller.
    The plant follows Fossen (2011, sec. 10.3): the rigid-body terms act on the absolute
    velocity nu, the hydrodynamic ones (added mass, its Coriolis, damping) on the relative
    velocity nu_r = nu - nu_c, nu_c = (J1^T V_c, 0)::

        M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g = tau,

    with nu_c_dot = -S(omega) nu_c for a current constant in the Earth frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ScenarioError
from sim_core.vehicle import VehicleParams

Array = NDArray[np.float64]

#: Sensor groups and the state indices each covers (x = [x, xdot, y, ydot, ..., psidot]).
SENSOR_GROUPS = ("pos", "vel", "ang", "rate")
_GROUP_INDEX = {"pos": (0, 2, 4), "vel": (1, 3, 5), "ang": (6, 8, 10), "rate": (7, 9, 11)}

#: ``raw``: one-sigma white noise on the 12-state at every step (m, m/s, rad, rad/s), the
#: figures of a navigation suite such a vehicle carries (its sensors at their own rates are
#: ``sim_core.sensors``' ``typical``; these were called ``typical`` before it existed).
#: - position: a USBL fix stays under 0.1 % of the slant range (Drms; "How accurate is
#:   USBL?", vivu.tv), 2 cm at a 20 m slant range; DVL-aided navigation smooths between fixes.
#:   The depth sensor is better (TE MS5837-30BA, Blue Robotics' Bar30: 2 mm depth resolution),
#:   but one sigma covers the group: the horizontal figure is kept.
#: - velocity: DVL (Water Linked DVL A50: +-0.1 cm/s long-term accuracy, 4-26 Hz pings,
#:   waterlinked.github.io/docs/dvl/dvl-a50). Single-ping scatter is not published; 0.5 cm/s
#:   (five times the long-term figure) is our assumption.
#: - angles: AHRS (Xsens MTi, user manual MT0100P sec. 4.2: 0.05 deg resolution, 0.2 deg
#:   repeatability, 0.5 deg static roll/pitch accuracy): 0.2 deg white noise; the static
#:   accuracy is a slow error, given as a bias if wanted (``sensor_bias``).
#: - rates: MEMS gyros (Xsens MTi-1: 0.007 deg/s/sqrt(Hz) noise density) sampled at
#:   100 Hz, 0.007 sqrt(50) = 0.05 deg/s.
SENSOR_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "none": (0.0, 0.0, 0.0, 0.0),
    "raw": (0.02, 0.005, math.radians(0.2), math.radians(0.007 * math.sqrt(50.0))),
}

#: Vehicle coefficients ``perturb`` may scale, by their names in the vehicle file.
_ADDED = ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot")
_LINEAR = ("X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r")
_QUADRATIC = ("X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr")
_INERTIA = ("Ix", "Iy", "Iz")
_CENTRES = ("x_g", "y_g", "z_g", "x_b", "y_b", "z_b")
PERTURBABLE = (
    "m",
    "weight",
    "buoyancy",
    *_INERTIA,
    *_CENTRES,
    *_ADDED,
    *_LINEAR,
    *_QUADRATIC,
)


def parse_groups(text: str, what: str = "sensor noise") -> tuple[float, float, float, float]:
    """``pos=0.01,vel=0.01,ang=0.0087,rate=0.0087`` as a 4-tuple; groups left out are 0.

    Raises
    ------
    ScenarioError
        Unknown group, a malformed or non-finite value.
    """
    values = dict.fromkeys(SENSOR_GROUPS, 0.0)
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, raw = part.partition("=")
        name = name.strip()
        if not sep or name not in values:
            raise ScenarioError(
                f"{what}: expected GROUP=VALUE with GROUP one of {', '.join(SENSOR_GROUPS)}, "
                f"got {part!r}"
            )
        try:
            values[name] = float(raw)
        except ValueError:
            raise ScenarioError(f"{what}: {name} is not a number: {raw.strip()!r}") from None
    return (values["pos"], values["vel"], values["ang"], values["rate"])


def parse_assignments(text: str, what: str, value: str) -> dict[str, float]:
    """``A=1.2,B=0.7`` as {name: number}; ``what`` and ``value`` name them in the errors.

    Raises
    ------
    ScenarioError
        A part without ``=``, or a value that is not a number.
    """
    out: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, raw = part.partition("=")
        if not sep:
            raise ScenarioError(f"{what}: expected NAME={value}, got {part!r}")
        try:
            out[name.strip()] = float(raw)
        except ValueError:
            raise ScenarioError(f"{what}: {name.strip()} is not a number: {raw!r}") from None
    return out


def parse_perturb(text: str) -> dict[str, float]:
    """``X_udot=1.2,Y_v=0.7`` as a mapping of coefficient names to multipliers."""
    return parse_assignments(text, "perturb", "MULTIPLIER")


def check_perturb(perturb: Mapping[str, float] | Sequence[tuple[str, float]]) -> None:
    """Refuse unknown names and multipliers that are not finite and positive."""
    items = perturb.items() if isinstance(perturb, Mapping) else perturb
    for name, factor in items:
        if name not in PERTURBABLE:
            raise ScenarioError(
                f"perturb: unknown coefficient {name!r} (known: the vehicle file's names, "
                f"{', '.join(PERTURBABLE)})"
            )
        if not (math.isfinite(factor) and factor > 0.0):
            raise ScenarioError(
                f"perturb: the multiplier of {name} must be finite and positive, got {factor}"
            )


def perturbed_params(
    params: VehicleParams, perturb: Mapping[str, float] | Sequence[tuple[str, float]]
) -> VehicleParams:
    """``params`` with the named coefficients multiplied (the plant of a model mismatch)."""
    check_perturb(perturb)
    f = dict(perturb.items() if isinstance(perturb, Mapping) else perturb)
    if not f:
        return params

    def scaled(names: Sequence[str], values: Sequence[float]) -> tuple[float, ...]:
        return tuple(v * f.get(n, 1.0) for n, v in zip(names, values, strict=True))

    r = scaled(_CENTRES, (*params.r_g, *params.r_b))
    return replace(
        params,
        name=f"{params.name} (perturbed)",
        m=params.m * f.get("m", 1.0),
        weight=params.weight * f.get("weight", 1.0),
        buoyancy=params.buoyancy * f.get("buoyancy", 1.0),
        inertia=scaled(_INERTIA, params.inertia),  # type: ignore[arg-type]
        r_g=r[:3],  # type: ignore[arg-type]
        r_b=r[3:],  # type: ignore[arg-type]
        added_mass=scaled(_ADDED, params.added_mass),
        linear_damping=scaled(_LINEAR, params.linear_damping),
        quadratic_damping=scaled(_QUADRATIC, params.quadratic_damping),
    )


def measurement_errors(
    n_steps: int,
    sigma: Sequence[float],
    bias: Sequence[float],
    seed: int,
) -> Array:
    """The error added to the state at each of the n_steps + 1 samples, (n_steps + 1, 12).

    Drawn up front (one standard normal per state entry and step, in that order) so that
    both engines add exactly the same numbers.
    """
    w = np.random.default_rng(seed).standard_normal((n_steps + 1, 12))
    s = np.zeros(12)
    b = np.zeros(12)
    for g, name in enumerate(SENSOR_GROUPS):
        idx = list(_GROUP_INDEX[name])
        s[idx] = sigma[g]
        b[idx] = bias[g]
    return np.asarray(w * s + b)


def measured(x: Array, meas: Array | None, k: int) -> Array:
    """What the sensors report at step k of the true state ``x``: ``x + meas[k]``, or ``x``
    without sensor errors (``meas`` None). The engines' sensing: the reference loop's, the
    fast engine's full solves; the compiled loops' is ``engines._stages.sense``."""
    return x if meas is None else np.asarray(x + meas[k])


def group_sigmas(sigma: Sequence[float]) -> Array:
    """The four groups' sigmas spread over the 12-state's entries (never below 1e-6), (12,)."""
    out = np.empty(12)
    for g, name in enumerate(SENSOR_GROUPS):
        out[list(_GROUP_INDEX[name])] = max(float(sigma[g]), 1e-6)
    return out


def led(tau_cmd: Array, lead: Array) -> Array:
    """The command sent when it leads the thrusters' lag: c[k] + (T/dt) (c[k] - c[k-1]) per
    axis (``lead``: T/dt, (6,)), by the engines' command path (``engines._command``, compiled
    on first use); ``tau_cmd`` itself for the plain command (all zeros)."""
    if not np.any(lead != 0.0) or tau_cmd.shape[0] < 2:
        return tau_cmd
    from sim_core.engines._command import led_commands

    return np.asarray(led_commands(np.ascontiguousarray(tau_cmd), np.asarray(lead, dtype=float)))


def lag_coefficients(dt: float, lags: Sequence[float]) -> Array:
    """a = exp(-dt / T) per axis (0 where T = 0: no lag), (6,)."""
    return np.array([math.exp(-dt / T) if T > 0.0 else 0.0 for T in lags])


def apply_actuators(
    sent: Array, prev: Array, a: Array, rate_limit: Array | None, dt: float
) -> Array:
    """The applied tau of one step from the command sent to the thrusters (reference engine;
    the fast engine writes the same arithmetic in its kernel)."""
    tau = a * prev + (1.0 - a) * sent
    if rate_limit is not None:
        step = rate_limit * dt
        tau = prev + np.clip(tau - prev, -step, step)
    return np.asarray(tau)
