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
from typing import Any

import numpy as np
from numba import njit
from numba.extending import register_jitable
from numpy.typing import NDArray

from sim_core.engines._allocation import lsq_mix, scale_mix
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


#: Where each part of a packed thruster set starts (``pack_thrusters``): its size n, the
#: allocation (1 scale, 2 lsq), whether a rate limit applies, the curves' points m; then B
#: (6 x n, row-major), B^+ (n x 6), the limits lo and hi, the dead bands, the lags'
#: coefficients, the rate limits per step, whether each thruster has a curve, the curves'
#: commands and thrusts (n x m each).
T_N, T_MODE, T_RATE, T_M, T_HEAD = 0, 1, 2, 3, 4
#: A run without thrusters (the box on the wrench): a packed set of size 0.
NO_THRUSTERS = np.zeros(T_HEAD)
#: The allocations by their packed code.
ALLOCATIONS = {"scale": 1, "lsq": 2}


def pack_thrusters(thrusters: Any, allocation: str, dt: float) -> F:
    """A vehicle's thrusters (``sim_core.thrusters.Thrusters``) and the loop's allocation as
    the one flat array the command path, the compiled loops and the filter's reckoning read
    (the layout above)."""
    units = thrusters.units
    n = len(units)
    m = max((len(t.curve) for t in units if t.curve is not None), default=0)
    B = thrusters.matrix
    rate = [t.rate_limit for t in units]
    head = [n, ALLOCATIONS[allocation], float(any(r is not None for r in rate)), m]
    curve_c = np.zeros((n, m))
    curve_f = np.zeros((n, m))
    for i, t in enumerate(units):
        if t.curve is not None:
            # A shorter curve is padded with its last point (the interpolation never reaches it).
            pts = list(t.curve) + [t.curve[-1]] * (m - len(t.curve))
            curve_c[i], curve_f[i] = zip(*pts, strict=True)
    parts = [
        np.array(head, dtype=np.float64),
        B.ravel(),
        np.linalg.pinv(B).ravel(),
        thrusters.lower,
        thrusters.upper,
        np.array([t.dead_band for t in units]),
        np.array([math.exp(-dt / t.time_constant) if t.time_constant > 0 else 0.0 for t in units]),
        np.array([r * dt if r is not None else math.inf for r in rate]),
        np.array([1.0 if t.curve is not None else 0.0 for t in units]),
        curve_c.ravel(),
        curve_f.ravel(),
    ]
    return np.ascontiguousarray(np.concatenate(parts))


@register_jitable
def thrust_of(demand: float, lo: float, hi: float, dead: float, curved: bool, c: F, f: F) -> float:
    """The thrust a thruster gives for a demand (N) within its limits: none inside its dead
    band; with a curve, the curve's thrust at the command the demand is sent as (the demand
    over the limit on its side, as ArduSub's linear output)."""
    if not curved:
        return 0.0 if abs(demand) <= dead else demand
    u = demand / hi if demand >= 0.0 else -demand / lo
    u = min(max(u, -1.0), 1.0)
    return float(np.interp(u, c, f))


@register_jitable
def thruster_path(
    cmd: F,
    kd: int,
    lead: F,
    lead_on: bool,
    tp: F,
    prev: F,
    last: F,
    demand: F,
    thrust: F,
    out: F,
) -> None:
    """The wrench applied (into ``out``, 6) by a vehicle's thrusters (``tp``, packed by
    :func:`pack_thrusters`) from the commands ``cmd``: the command of step ``kd`` with its
    lead (as :func:`command_path`), allocated to thrust demands (``demand``, n: ``scale`` or
    ``lsq``, ``engines._allocation``, the search from the last step's demands ``last``, which
    may be ``demand`` itself), then per thruster its dead band or curve, its lag from
    the last thrust ``prev`` and its rate limit (``thrust``, n; may be ``prev`` itself), and
    the configuration matrix to the body wrench."""
    n = int(tp[T_N])
    m = int(tp[T_M])
    o = T_HEAD
    # Contiguous copies (a few hundred bytes): numba types a slice of ``tp`` as of any
    # layout, and the allocation's loops over B and its pseudo-inverse compile slower so.
    B = np.ascontiguousarray(tp[o : o + 6 * n]).reshape((6, n))
    o += 6 * n
    pinv = np.ascontiguousarray(tp[o : o + 6 * n]).reshape((n, 6))
    o += 6 * n
    lo, hi = np.ascontiguousarray(tp[o : o + n]), np.ascontiguousarray(tp[o + n : o + 2 * n])
    dead = tp[o + 2 * n : o + 3 * n]
    lag_a = tp[o + 3 * n : o + 4 * n]
    rate = tp[o + 4 * n : o + 5 * n]
    curved = tp[o + 5 * n : o + 6 * n]
    o += 6 * n
    cc = tp[o : o + n * m].reshape((n, m))
    cf = tp[o + n * m : o + 2 * n * m].reshape((n, m))
    u = np.zeros(6)
    for a in range(6):
        u[a] = cmd[kd, a] if kd >= 0 else 0.0
        if lead_on and kd >= 1:
            u[a] += lead[a] * (cmd[kd, a] - cmd[kd - 1, a])
    if int(tp[T_MODE]) == 1:
        scale_mix(u, pinv, lo, hi, demand)
    else:
        lsq_mix(u, B, pinv, lo, hi, last, demand)
    rate_on = tp[T_RATE] != 0.0
    for i in range(n):
        v = thrust_of(demand[i], lo[i], hi[i], dead[i], curved[i] != 0.0, cc[i], cf[i])
        p = prev[i]
        v = lag_a[i] * p + (1.0 - lag_a[i]) * v
        if rate_on:
            v = p + min(max(v - p, -rate[i]), rate[i])
        thrust[i] = v
    for a in range(6):
        s = 0.0
        for i in range(n):
            s += B[a, i] * thrust[i]
        out[a] = s
