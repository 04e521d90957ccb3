"""Navigation filters: estimate stages (``sim_core.estimators``) for a multi-rate sensor suite
(``sim_core.sensors``), whose report holds NaN where no sample arrived.

``hold``
    What a loop without a filter does: each entry keeps its last sample (the DVL's
    body-frame velocity turned into the Earth frame with the last attitude).

``ekf``
    An extended Kalman filter over the vehicle's kinematics in the controller's own
    coordinates, s = (x, xdot, y, ydot, z, zdot, phi, phidot, theta, thetadot, psi,
    psidot): each of the six axes a constant-velocity model driven by white acceleration
    (spectral density ``q_lin`` (m/s^2)^2/Hz for x, y, z, ``q_ang`` (rad/s^2)^2/Hz for the
    angles), so the position is predicted by the velocity between fixes; told of the
    controller's model and the loop (delay, saturation, lag, lead), it adds the accelerations
    the model gives for the force and moment it reckons the thrusters applied. Each sample that
    arrives is one scalar update, as it arrives (position fix, depth, attitude and rates:
    linear; the DVL: h(s) = R(phi, theta, psi)^T (xdot, ydot, zdot), linearized at the
    estimate, its attitude columns by central differences). A sample that is ``lat`` steps
    old (the fix's latency) is compared with the estimate moved back by its rate over that
    time. Measurement variances are the
    suite's sigmas squared times ``r_scale``. The controller is given the estimate predicted
    over the control delay it was told of (position and angles moved by their rates).

The helpers are ``register_jitable``: plain Python for the reference engine, compiled into
the stage where the fast engine compiles it. The filter's settings (q_lin, q_ang, r_scale)
are a parameter group a study may tune with the
gains. After the INS Kalman filters of Fossen's MSS and robot_localization's ekf_node (a
constant-velocity model, sensors fused as they arrive).
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from sim_core.engines._command import NO_THRUSTERS, T_N, command_path, thruster_path
from sim_core.engines._frames import body_velocity, earth_velocity
from sim_core.engines._kernels import N_PRM, P_TAUMAX, derivative
from sim_core.estimators import Estimator

Array = NDArray[np.float64]

#: The memory of the filters: estimate (12), covariance (144, row-major), started flag, the
#: applied force and moment it reckons (6), and with thrusters the thrusts it reckons (up to
#: 12) and the allocation's last demand of them (up to 12).
S0, P0, STARTED, TAU0, THR0, DEM0 = 0, 12, 156, 157, 163, 175
N_STATE = 187
#: Settings: q_lin, q_ang, prediction steps, r_scale, the 12 entries' sigmas and their
#: sensors' latencies in steps; then what it knows of the loop for its prediction: whether it
#: uses the model, the delay in steps, saturation, the lag's coefficients (6), the lead's
#: T / dt (6); whether the velocities sampled are a DVL's in the body frame (1) or the
#: 12-state's own Earth-frame rates (0: the ``raw`` preset); and the controller's model
#: (``engines._packing.vehicle_vector``); then the vehicle's thrusters as the command path
#: reads them (``engines._command.pack_thrusters``, from ``PRM0 + N_PRM``).
Q_LIN, Q_ANG, PRED, R_SCALE, SIG0, LAT0 = 0, 1, 2, 3, 4, 16
MODEL, DELAY, SAT, LAG0, LEAD0, BODY_VEL, PRM0 = 28, 29, 30, 31, 37, 43, 44
VEL = (1, 3, 5)


#: The hold's memory: the last samples (12), the last Earth-frame velocity (3).
N_HOLD = 15


def hold(k: int, dt: float, y: Array, cmd: Array, state: Array, params: Array, out: Array) -> None:
    """Each entry keeps its last sample (every sensor reports at step 0); the DVL's velocity
    in the Earth frame."""
    for i in range(12):
        if math.isfinite(y[i]):
            state[i] = y[i]
    for i in range(12):
        out[i] = state[i]
    if math.isfinite(y[1]):
        vb = np.empty(3)
        ve = np.empty(3)
        vb[0], vb[1], vb[2] = y[1], y[3], y[5]
        earth_velocity(state[6], state[8], state[10], vb, ve)
        state[12], state[13], state[14] = ve[0], ve[1], ve[2]
    out[1], out[3], out[5] = state[12], state[13], state[14]


@register_jitable
def _start(y: Array, state: Array, params: Array) -> None:
    """The first estimate: the first samples (every sensor reports at step 0), the DVL's
    velocity turned into the Earth frame; the covariance their variances."""
    for i in range(12):
        state[S0 + i] = y[i] if math.isfinite(y[i]) else 0.0
    if params[BODY_VEL] != 0.0:
        vb = np.empty(3)
        ve = np.empty(3)
        vb[0], vb[1], vb[2] = state[1], state[3], state[5]
        earth_velocity(state[6], state[8], state[10], vb, ve)
        state[1], state[3], state[5] = ve[0], ve[1], ve[2]
    for i in range(144):
        state[P0 + i] = 0.0
    for i in range(12):
        sig = params[SIG0 + i]
        state[P0 + 13 * i] = max(sig * sig * params[R_SCALE], 1e-12)
    state[STARTED] = 1.0


@register_jitable
def _acceleration(k: int, cmd: Array, state: Array, params: Array, acc: Array) -> None:
    """The accelerations of the last step (6) by the controller's model at the estimate,
    under the force and moment the thrusters applied as the filter reckons them: the command
    of step k - 1 - delay with its lead, saturated, through the lag (the actuate stage's
    arithmetic, ``engines._command.command_path``; a rate limit is not modelled), or with
    thrusters allocated and through each thruster (``engines._command.thruster_path``, the
    rate limits included). No disturbance: it is the model's error."""
    prm = params[PRM0 : PRM0 + N_PRM]
    applied = state[TAU0 : TAU0 + 6]
    tp = params[PRM0 + N_PRM :]
    if tp[T_N] > 0:
        # The thrusters' path, from the thrusts it reckoned last (THR0).
        n = int(tp[T_N])
        thrust = state[THR0 : THR0 + n]
        demand = state[DEM0 : DEM0 + n]
        kd = k - 1 - int(params[DELAY])
        lead = params[LEAD0 : LEAD0 + 6]
        thruster_path(cmd, kd, lead, True, tp, thrust, demand, demand, thrust, applied)
    else:
        command_path(
            cmd,
            k - 1 - int(params[DELAY]),
            params[LEAD0 : LEAD0 + 6],
            True,
            params[SAT] != 0.0,
            prm[P_TAUMAX : P_TAUMAX + 6],
            True,
            params[LAG0 : LAG0 + 6],
            False,
            applied,
            applied,
            applied,
        )
    xdot = np.empty(12)
    zero = np.zeros(6)
    derivative(
        state[S0 : S0 + 12],
        state[TAU0 : TAU0 + 6],
        zero,
        prm,
        xdot,
        np.empty(6),
        np.empty(6),
        np.empty((10, 6, 6)),
        np.empty((5, 3, 3)),
    )
    for i in range(6):
        acc[i] = xdot[2 * i + 1]


@register_jitable
def _predict(k: int, dt: float, cmd: Array, state: Array, params: Array) -> None:
    """s <- F s (+ the model's accelerations), P <- F P F^T + Qd, F the constant-velocity
    model of each axis (the model's Jacobian is left out: over a step its terms are small
    beside the process noise)."""
    acc = np.zeros(6)
    if params[MODEL] != 0.0:
        _acceleration(k, cmd, state, params, acc)
    for a in range(6):
        state[S0 + 2 * a] += dt * state[S0 + 2 * a + 1] + 0.5 * dt * dt * acc[a]
        state[S0 + 2 * a + 1] += dt * acc[a]
    for a in range(6):  # rows: F P
        i = 2 * a
        for j in range(12):
            state[P0 + 12 * i + j] += dt * state[P0 + 12 * (i + 1) + j]
    for a in range(6):  # columns: (F P) F^T
        j = 2 * a
        for i in range(12):
            state[P0 + 12 * i + j] += dt * state[P0 + 12 * i + j + 1]
    for a in range(6):
        q = params[Q_LIN] if a < 3 else params[Q_ANG]
        i = P0 + 12 * (2 * a) + 2 * a
        state[i] += q * dt**3 / 3.0
        state[i + 1] += q * dt**2 / 2.0
        state[i + 12] += q * dt**2 / 2.0
        state[i + 13] += q * dt


@register_jitable
def _update(state: Array, H: Array, innov: float, r: float, PH: Array) -> None:
    """One scalar measurement: innovation ``innov``, Jacobian row ``H`` (12), variance r."""
    for i in range(12):
        acc = 0.0
        for j in range(12):
            acc += state[P0 + 12 * i + j] * H[j]
        PH[i] = acc
    s = r
    for i in range(12):
        s += H[i] * PH[i]
    for i in range(12):
        state[S0 + i] += PH[i] / s * innov
    for i in range(12):
        for j in range(12):
            state[P0 + 12 * i + j] -= PH[i] * PH[j] / s


@register_jitable
def _dvl(y: Array, state: Array, params: Array, H: Array, PH: Array) -> None:
    """The DVL's three body-frame velocities, one scalar update each."""
    h = np.empty(3)
    hp = np.empty(3)
    hm = np.empty(3)
    s = state[S0 : S0 + 12]
    eps = 1e-6
    for m in range(3):
        body_velocity(s, h)
        for i in range(12):
            H[i] = 0.0
        for c in VEL:  # d h / d velocity: the row of R^T, by unit perturbations (h is linear)
            v0 = s[c]
            s[c] = v0 + 1.0
            body_velocity(s, hp)
            s[c] = v0
            H[c] = hp[m] - h[m]
        for c in (6, 8, 10):
            a0 = s[c]
            s[c] = a0 + eps
            body_velocity(s, hp)
            s[c] = a0 - eps
            body_velocity(s, hm)
            s[c] = a0
            H[c] = (hp[m] - hm[m]) / (2.0 * eps)
        sig = params[SIG0 + VEL[m]]
        _update(state, H, y[VEL[m]] - h[m], sig * sig * params[R_SCALE], PH)


def ekf(k: int, dt: float, y: Array, cmd: Array, state: Array, params: Array, out: Array) -> None:
    """One step of the filter: predict, fuse what arrived, give the delay-predicted estimate."""
    if state[STARTED] == 0.0:
        _start(y, state, params)
    else:
        _predict(k, dt, cmd, state, params)
        H = np.zeros(12)
        PH = np.empty(12)
        for i in range(12):
            body = params[BODY_VEL] != 0.0 and (i == 1 or i == 3 or i == 5)
            if body or not math.isfinite(y[i]):
                continue
            for j in range(12):
                H[j] = 0.0
            H[i] = 1.0
            # A sample ``lat`` steps old: compared with the estimate moved back by its rate
            # over that time (h = s_i - lat dt s_rate), so a late fix does not drag the
            # estimate back along the path.
            back = params[LAT0 + i] * dt
            pred = state[S0 + i]
            if back > 0.0 and i % 2 == 0:
                H[i + 1] = -back
                pred -= back * state[S0 + i + 1]
            sig = params[SIG0 + i]
            _update(state, H, y[i] - pred, sig * sig * params[R_SCALE], PH)
        if params[BODY_VEL] != 0.0 and math.isfinite(y[1]):
            _dvl(y, state, params, H, PH)
    d = params[PRED] * dt
    for a in range(6):
        out[2 * a] = state[S0 + 2 * a] + d * state[S0 + 2 * a + 1]
        out[2 * a + 1] = state[S0 + 2 * a + 1]


#: The filter's settings a study may tune, with their defaults (see ``ekf_stage``).
DEFAULT_Q_LIN = 0.01
DEFAULT_Q_ANG = 0.01


def hold_stage() -> Estimator:
    """The loop with a multi-rate suite and no filter."""
    return Estimator(hold, N_HOLD, (), "hold")


def ekf_stage(
    sigmas: Array,
    pred_steps: int,
    q_lin: float,
    q_ang: float,
    r_scale: float,
    latency: NDArray[np.int64] | None = None,
    model: tuple[Array, bool, Array, Array] | None = None,
    body_velocity: bool = True,
    thrusters: Array = NO_THRUSTERS,
) -> Estimator:
    """The filter for a suite of these ``sigmas`` (12) and sample ``latency`` (steps, 12),
    predicting ``pred_steps`` (the control delay) ahead. ``model``: the controller's model
    (``engines._packing.vehicle_vector``), saturation, the lag's coefficients and the lead's
    T / dt, for a prediction by the commands sent (None: constant velocity); ``thrusters``:
    the vehicle's thrusters and allocation (``engines._command.pack_thrusters``) when the loop
    flies them, whose path the prediction's applied force follows.
    ``body_velocity``: the velocities are a DVL's, in the body frame (False: the ``raw``
    preset's noisy Earth-frame rates of the 12-state, fused as they are)."""
    lat = np.zeros(12) if latency is None else np.asarray(latency, dtype=np.float64)
    if model is None:
        loop = np.zeros(15)
        prm = np.zeros(N_PRM)
    else:
        prm, sat, lag_a, lead = model
        loop = np.array([1.0, float(pred_steps), float(sat), *lag_a, *lead])
    params = (
        q_lin,
        q_ang,
        float(pred_steps),
        r_scale,
        *(float(s) for s in sigmas),
        *(float(v) for v in lat),
        *(float(v) for v in loop),
        1.0 if body_velocity else 0.0,
        *(float(v) for v in prm),
        *(float(v) for v in thrusters),
    )
    return Estimator(ekf, N_STATE, params, "ekf")
