"""An excitation plan: a mission that moves a vehicle on every axis at once, inside its
limits, so that its log identifies its parameters (``sdre-tune identify --plan``).

The reference is a multisine per axis (Schroeder phases for a low crest factor; each axis on
its own harmonics of one period, so no two axes share a frequency and each one's response is
told apart from the others'), flown by the vehicle's own controller (the SDRE with Bryson's
baseline) at depth. The speeds are bounded so that the damping the start vehicle expects
takes at most ``thrust_share`` of each axis's thrust (the rest is left for the acceleration
and the controller), roll and pitch stay within ``tilt_deg``, the depth within
``depth -/+ heave``; the sum of the tones' amplitudes bounds each axis (the envelope the
plan's description states). Spread over 0.02-0.5 Hz: the low tones reach the quadratic
damping's speeds, the high ones the added mass's accelerations.
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core.identify import IdentificationError
from sim_core.names import AXES, DOF
from sim_core.vehicle import VehicleParams

Array = NDArray[np.float64]

PERIOD_S = 50.0
TONES = 4


def _speed_limit(lin: float, quad: float, tau: float, share: float) -> float:
    """The speed at which |lin| v + |quad| v^2 = share * tau."""
    a, b, c = abs(quad), abs(lin), share * tau
    if a == 0.0:
        return c / b if b > 0 else math.inf
    return (-b + math.sqrt(b * b + 4.0 * a * c)) / (2.0 * a)


def _multisine(
    t: Array, harmonics: list[int], speed: float, bound: float
) -> tuple[Array, Array, float]:
    """A position-like signal and its rate: tones at the ``harmonics`` of ``PERIOD_S`` with
    equal rate amplitudes (their sum ``speed``), scaled down so that the amplitudes' sum is
    at most ``bound``; Schroeder's phases."""
    f = np.array(harmonics, dtype=np.float64) / PERIOD_S
    w = 2.0 * math.pi * f
    n = len(f)
    amp = (speed / n) / w
    scale = min(1.0, bound / float(amp.sum()))
    amp = amp * scale
    phase = -math.pi * np.arange(n) * (np.arange(n) + 1) / n
    arg = w[None, :] * t[:, None] + phase[None, :]
    return (amp * np.sin(arg)).sum(axis=1), (amp * w * np.cos(arg)).sum(axis=1), float(amp.sum())


def _shown(v: float, unit: str) -> float:
    """A bound in the unit the plan's description gives it (rad shown in deg)."""
    return v if unit == "m" else math.degrees(v)


def excitation_plan(
    vehicle: VehicleParams,
    vehicle_ref: str,
    *,
    seconds: float = 300.0,
    depth: float = 5.0,
    heave: float = 1.0,
    tilt_deg: float = 10.0,
    thrust_share: float = 0.5,
    step: float = 0.1,
) -> dict[str, Any]:
    """The plan as a mission document (``docs/reference/missions.md``): a ``samples``
    reference of the pose and its rates, the heading given by it, the navigation loop.

    Raises
    ------
    IdentificationError
        A setting out of range (one line).
    """
    for label, v, lo, hi in (
        ("seconds", seconds, 60.0, 3600.0),
        ("depth", depth, 1.0, 1000.0),
        ("heave", heave, 0.1, 10.0),
        ("tilt_deg", tilt_deg, 1.0, 30.0),
        ("thrust_share", thrust_share, 0.1, 0.9),
    ):
        if not lo <= v <= hi:
            raise IdentificationError(f"plan: {label} must be between {lo:g} and {hi:g}, got {v:g}")
    if heave >= depth:
        raise IdentificationError(
            f"plan: heave ({heave:g} m) must be less than the depth ({depth:g} m)"
        )
    t = np.arange(0.0, seconds + step / 2, step)
    ramp = np.clip(t / 10.0, 0.0, 1.0)  # 10 s from rest, so the start is the rest pose
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)
    dramp = np.where(t < 10.0, 6.0 * (t / 10.0) * (1.0 - t / 10.0) / 10.0, 0.0)
    pose = np.zeros((len(t), 6))
    rate = np.zeros((len(t), 6))
    bounds = {
        0: 4.0,
        1: 4.0,
        2: heave,
        3: math.radians(tilt_deg),
        4: math.radians(tilt_deg),
        5: math.radians(90.0),
    }
    envelope: list[tuple[str, float, str, float]] = []
    # Every axis is excited at once: each axis's capacity alone is not there when the others
    # pull too.
    thr, full = vehicle.thrusters, vehicle.full_scale
    for i in range(6):
        harmonics = [1 + i + 6 * k for k in range(TONES)]  # 1..24 of a 50 s period: 0.02-0.48 Hz
        v = _speed_limit(
            vehicle.linear_damping[i],
            vehicle.quadratic_damping[i],
            full[i],
            thrust_share,
        )
        v = min(v, 1.0 if i < 3 else math.radians(60.0))
        s, ds, reach = _multisine(t, harmonics, v, bounds[i])
        pose[:, i] = ramp * s
        rate[:, i] = ramp * ds + dramp * s
        envelope.append((DOF[i], reach, "m" if i < 3 else "deg", v))
    pose[:, 2] += depth
    text = io.StringIO()
    cols = [*AXES, *(f"{a}_dot" for a in AXES)]
    text.write(",".join(["t", *cols]) + "\n")
    for k in range(len(t)):
        text.write(",".join(f"{v:.6g}" for v in (t[k], *pose[k], *rate[k])) + "\n")
    bounded = "; ".join(
        f"{d} +-{_shown(r, u):.2g} {u}, up to {_shown(sp, u):.2g} {u}/s" for d, r, u, sp in envelope
    )
    return {
        "name": f"{vehicle.name}-excitation",
        "description": (
            f"Excitation plan for {vehicle.name}: a multisine on every axis for {seconds:g} s at "
            f"{depth:g} m ({bounded}); fly it, log it (docs/reference/logs.md), then "
            "sdre-tune identify LOG.csv"
        ),
        "vehicle": vehicle_ref,
        "reference": {"kind": "samples", "csv": text.getvalue()},
        "duration": float(seconds),
        "heading": "given",
        "start": "path",
        "saturation": True,
        "disturbance": False,
        "loop": {
            "sensors": "typical",
            "estimator": "ekf",
            "command": "lead",
            "delay": 0.02,
            # The box lagged 0.1 s, or the vehicle's own thrusters (each its own lag), mixed
            # as ArduSub mixes them; the log then holds the wrench they gave.
            **({"thruster_lag": 0.1} if thr is None else {"allocation": "scale"}),
        },
        "baseline": {"rule": "bryson"},
    }
