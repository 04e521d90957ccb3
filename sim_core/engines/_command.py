"""The command path and the divergence check, each written once.

The command path is what reaches the water from the commands the law computed: the command
of step k - delay (none before the first arrives), with its lead u + T du/dt when the command
leads the thrusters' lag, saturated at the thrusters' limits, through the first-order lag
a tau[k-1] + (1 - a) u and the rate limit (``sim_core.realism`` describes each effect). Three
places need that arithmetic and all three call :func:`command_path`: the compiled actuate
stage (``_stages.actuate``, both compiled loops), ``realism.led`` (the command sent, stored
with every result) and the EKF's reckoning of the applied force (``sim_core.navigation``).

The reference engine (``sim_core.simulate._run_reference``) keeps its own numpy version on
purpose: it is the oracle the fast engine is checked against, so it must not share the code
it checks (``tests/sim_core/test_fast_engine.py`` and the agreement helper compare them).

The functions are ``register_jitable``: compiled into a numba caller, plain Python anywhere
else (the fast engine's Python driver checks the steps it solves before the kernel runs with
the same :func:`divergence_code` the kernels use).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable
from numpy.typing import NDArray

from sim_core.engines._cache import use_source_keyed_cache
from sim_core.vehicle import PITCH_LIMIT

use_source_keyed_cache()

F = NDArray[np.float64]

#: The exit codes of the divergence check (the kernels' own exit codes share the numbering).
NONFINITE = 2
BOUND = 3
EULER = 4


@register_jitable
def ok_pitch(theta: float, coslim: float) -> bool:
    """Whether the pitch ``theta`` is finite and |cos(theta)| at least ``coslim``: away from
    the Euler singularity at +-90 deg."""
    return math.isfinite(theta) and abs(math.cos(theta)) >= coslim


@register_jitable
def divergence_code(xk: F, zk: F, bound: float, coslim: float) -> int:
    """-1 when the loop may go on from state ``xk`` (12) with reference ``zk`` (12), else the
    exit code that ends it: a non-finite state, a position error beyond ``bound`` (m, the
    largest of the three axes), a pitch at the Euler singularity (``coslim``: |cos| below it;
    -1 never)."""
    for i in range(12):
        if not math.isfinite(xk[i]):
            return NONFINITE
    err = 0.0
    for i in range(3):
        err = max(err, abs(zk[2 * i] - xk[2 * i]))
    if err > bound:
        return BOUND
    if not ok_pitch(xk[8], coslim):
        return EULER
    return -1


def divergence_reason(code: int, xk: F, zk: F, bound: float) -> str:
    """The words a run's result gives for the divergence code ``code`` at state ``xk``
    (both engines word it alike: the reference engine's ``EulerSingularityError``)."""
    if code == NONFINITE:
        return "non-finite state"
    if code == BOUND:
        err = float(np.max(np.abs(zk[0:6:2] - xk[0:6:2])))
        return f"position error {err:.3g} m exceeds the bound {bound:g} m"
    return (
        "EulerSingularityError: pitch within "
        f"{90.0 - math.degrees(PITCH_LIMIT):.1f} deg of the Euler singularity at +-90 deg"
    )


@register_jitable
def command_path(
    cmd: F,
    kd: int,
    lead: F,
    lead_on: bool,
    saturation: bool,
    lim: F,
    actuators: bool,
    lag_a: F,
    rate_on: bool,
    rate_step: F,
    prev: F,
    out: F,
) -> None:
    """The force and moment applied (into ``out``, 6) from the commands ``cmd`` (steps, 6):
    the command of step ``kd`` (the step k less the delay; zero when ``kd`` < 0), plus
    ``lead`` (T / dt per axis) times its change from step ``kd`` - 1 when ``lead_on``,
    clipped to +-``lim`` when ``saturation``; with ``actuators``, through the lag
    ``lag_a`` a prev + (1 - a) u from the last applied ``prev`` and, when ``rate_on``, a
    change of at most ``rate_step`` per step. ``out`` may be ``prev`` itself."""
    for m in range(6):
        u = cmd[kd, m] if kd >= 0 else 0.0
        if lead_on and kd >= 1:
            u += lead[m] * (cmd[kd, m] - cmd[kd - 1, m])
        if saturation:
            u = min(max(u, -lim[m]), lim[m])
        if actuators:
            p = prev[m]
            u = lag_a[m] * p + (1.0 - lag_a[m]) * u
            if rate_on:
                u = p + min(max(u - p, -rate_step[m]), rate_step[m])
        out[m] = u


@njit(cache=True)
def led_commands(cmd: F, lead: F) -> F:
    """The command sent at every step (a copy of ``cmd``, (steps, 6)) when it leads the
    thrusters' lag by ``lead`` (T / dt per axis): the command path with no delay, limit or
    lag."""
    out = np.empty_like(cmd)
    none = np.zeros(6)
    for k in range(cmd.shape[0]):
        command_path(cmd, k, lead, True, False, none, False, none, False, none, none, out[k])
    return out
