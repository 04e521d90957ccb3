"""The stages of one step of the compiled closed loop, each written once, and the records the
loops take.

A step is: check the state (divergence, the Euler singularity) -> sense (what the sensors
report of the true state) -> estimate (the state the controller is given) -> control (the
SDRE model at that state, the Riccati solve, eqs. (20)-(22)) -> actuate (delay, saturation,
thruster lag, rate limit) -> deliver (a plug-in setting's stage, when the run has one) ->
plant (RK4 on the plant's vehicle in its current). The scalar
loop (``_loop.run``) and the lockstep loop of several conditions (``_lanes.run_lanes``) call
the same stage functions; they differ only in how the Riccati equation is solved (one lane,
or all lanes on a shared Schur form).

The loops take a few records (``_records``) instead of dozens of arrays and flags.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sim_core.engines._command import T_N, command_path, divergence_code, ok_pitch, thruster_path
from sim_core.engines._frames import body_velocity
from sim_core.engines._kernels import (
    I64,
    M_ACL,
    M_LU,
    M_R1,
    P_COSLIM,
    P_MASS,
    P_TAUMAX,
    V_G6,
    V_K1,
    V_K2,
    V_K3,
    V_K4,
    V_NC,
    V_NU,
    V_RHS,
    V_S,
    V_TMP,
    V_V12,
    V_XS,
    W_JI,
    F,
    derivative,
    derivative_current,
    lu_solve,
    model,
    restoring,
)
from sim_core.engines._records import EstimatorRec, LawRec, LoopRec, PluginRec, WorkRec


@njit(cache=True, inline="always")
def check(xk: F, zk: F, bound: float, coslim: float) -> int:
    """-1 when the loop may go on from state ``xk``, else the exit code that ends it
    (``_command.divergence_code``: non-finite, past the bound, the Euler singularity)."""
    return divergence_code(xk, zk, bound, coslim)


@njit(cache=True, inline="always")
def sense(x: F, k: int, meas: F, loop: LoopRec, out: F) -> F:
    """What the sensors report at step k of the true trajectory ``x`` (into ``out``):
    without sensor errors the state ``x[k]`` itself (``meas`` then has one row, unread); raw
    sensors ``x[k] + meas[k]``; a multi-rate suite (``sim_core.sensors``) each entry of the
    state ``loop.lat`` steps old plus its noise (NaN: no sample this step), the DVL's
    velocity in the body frame."""
    xk: F = x[k]
    if not loop.noisy:
        return xk
    if not loop.suite:
        for i in range(12):
            out[i] = xk[i] + meas[k, i]
        return out
    for i in range(12):
        j = max(k - loop.lat[i], 0)
        out[i] = x[j, i] + meas[k, i]
    v = np.empty(3)
    body_velocity(x[max(k - loop.lat[1], 0)], v)
    out[1] = v[0] + meas[k, 1]
    out[3] = v[1] + meas[k, 3]
    out[5] = v[2] + meas[k, 5]
    return out


@njit(cache=True, inline="always")
def estimate(est: EstimatorRec, k: int, dt: float, y: F, cmd: F, state: F, done: I64, out: F) -> F:
    """The estimate of step k (into ``out``), by the estimate stage ``est.fn`` from the
    sensors' report ``y`` and the commands so far, unless step k was estimated already
    (``done[0]``: the last step estimated)."""
    if k > done[0]:
        est.fn(k, dt, y, cmd, state, est.params, out)
        done[0] = k
    return out


@njit(cache=True, inline="always")
def sdc(yk: F, prm: F, rd: F, Aeta: F, Bv: F, G: F, ws: WorkRec) -> None:
    """The SDC model at ``yk``: A_eta and B_v (the rate rows of A and B), and
    G = B_v R^-1 B_v^T (E = B R^-1 B^T among the rates; its other entries are zero)."""
    model(yk, prm, Aeta, Bv, ws.vecs[V_NU], ws.m6, ws.m3)
    for i in range(6):
        for j in range(6):
            s = 0.0
            for m in range(6):
                s += Bv[i, m] * Bv[j, m] / rd[m]
            G[i, j] = s


@njit(cache=True)
def feedforward_table(z: F, acc: F, prm: F, out: F) -> None:
    """tau_ff along the reference (into ``out``, (n + 1, 6)) from the SDC form of the
    controller's model at each reference state: eta_ddot_d = A_eta eta_dot_d + B_v tau_ff
    - B_v g, so tau_ff = B_v^-1 (eta_ddot_d - A_eta eta_dot_d) + g with B_v^-1 = M J^-1.
    (The reference engine computes it in the body frame, ``Scenario.feedforward_trajectory``:
    the two check each other.)"""
    Aeta, Bv = np.empty((6, 6)), np.empty((6, 6))
    nu, g6, r = np.empty(6), np.empty(6), np.empty(6)
    m6, m3 = np.zeros((10, 6, 6)), np.zeros((5, 3, 3))
    for k in range(z.shape[0]):
        zk = z[k]
        model(zk, prm, Aeta, Bv, nu, m6, m3)
        restoring(zk[6::2], prm, g6)
        for i in range(6):
            s = acc[k, i]
            for j in range(6):
                s -= Aeta[i, j] * zk[2 * j + 1]
            r[i] = s
        Ji = m6[W_JI]
        for j in range(6):
            s = 0.0
            for i in range(6):
                s += Ji[j, i] * r[i]
            out[k, j] = prm[P_MASS + j] * s + g6[j]


@njit(cache=True, inline="always")
def control(
    P: F,
    A: F,
    Bv: F,
    G: F,
    yk: F,
    zk: F,
    dfk: F,
    ffk: F,
    law: LawRec,
    prm: F,
    out: F,
    ws: WorkRec,
) -> bool:
    """The SDRE law with its compensator, eqs. (20)-(22), into ``out`` (6):
    s = (P E - A^T)^-1 (Q z - P B d6), u = -R^-1 B^T (P y - s), with d6 the restoring forces
    (and the disturbance, when known). With the feedforward's share f = ``law.ff_share``
    > 0 it is (1 - f) u + f (-R^-1 B^T P (y - z) + tau_ff - Delta_f) (``ffk``: tau_ff of
    the reference step; Delta_f when known): the paper's terms are not needed at f = 1.
    False if the tracking system is singular (the step then needs a full Riccati solve)."""
    n = 12
    g6, rhs, svec, v12 = ws.vecs[V_G6], ws.vecs[V_RHS], ws.vecs[V_S], ws.vecs[V_V12]
    tmp = ws.vecs[V_TMP]
    PE, F_, LU = ws.mats[M_R1], ws.mats[M_ACL], ws.mats[M_LU]
    f = law.ff_share
    if f == 1.0:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += P[i, j] * (yk[j] - zk[j])
            v12[i] = s
        for m in range(6):
            s = 0.0
            for i in range(6):
                s += Bv[i, m] * v12[2 * i + 1]
            out[m] = -s / law.rd[m] + ffk[m] - (dfk[m] if law.dist_known else 0.0)
        return True
    restoring(yk[6::2], prm, g6)
    for i in range(6):
        tmp[i] = -g6[i] + (dfk[i] if law.dist_known else 0.0)
    for i in range(n):
        v12[i] = 0.0
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += Bv[i, j] * tmp[j]
        v12[2 * i + 1] = s  # B d6
    # P E: E is G among the rates only.
    for i in range(n):
        for j in range(6):
            s = 0.0
            for m in range(6):
                s += P[i, 2 * m + 1] * G[m, j]
            PE[i, 2 * j] = 0.0
            PE[i, 2 * j + 1] = s
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * v12[j]
            F_[i, j] = PE[i, j] - A[j, i]
        rhs[i] = law.qd[i] * zk[i] - s
    if not lu_solve(F_, rhs, LU, ws.piv, svec):
        return False
    if f == 0.0:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += P[i, j] * yk[j]
            v12[i] = s - svec[i]
        for m in range(6):
            s = 0.0
            for i in range(6):
                s += Bv[i, m] * v12[2 * i + 1]
            out[m] = -s / law.rd[m]
        return True
    # The blend: P y - (1 - f) s - f P z, then the feedforward's share.
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * (yk[j] - f * zk[j])
        v12[i] = s - (1.0 - f) * svec[i]
    for m in range(6):
        s = 0.0
        for i in range(6):
            s += Bv[i, m] * v12[2 * i + 1]
        known = dfk[m] if law.dist_known else 0.0
        out[m] = -s / law.rd[m] + f * (ffk[m] - known)
    return True


@njit(cache=True, inline="always")
def actuate(tau_cmd: F, tau: F, k: int, loop: LoopRec, prm: F, thrust: F, thrust_cmd: F) -> None:
    """tau[k]: the command of step k - ``delay`` (none before), with its lead when the
    command compensates the lag; on the box, saturated, through the lag and the rate limit
    (``_command.command_path``); with thrusters (``loop.thr``), allocated, through each
    thruster's dead band, lag and rate limit and its configuration matrix
    (``_command.thruster_path``: ``thrust[k]`` and ``thrust_cmd[k]``)."""
    if loop.thr[T_N] > 0:
        prev_f = thrust[k - 1] if k > 0 else np.zeros(thrust.shape[1])
        last = thrust_cmd[k - 1] if k > 0 else np.zeros(thrust.shape[1])
        thruster_path(
            tau_cmd, k - loop.delay, loop.lead, loop.lead_on, loop.thr, prev_f, last,
            thrust_cmd[k], thrust[k], tau[k],
        )  # fmt: skip
        return
    # Before the first step the thrusters were at rest: a zero row stands for tau[-1].
    prev = tau[k - 1] if k > 0 else np.zeros(6)
    lim = prm[P_TAUMAX : P_TAUMAX + 6]
    command_path(
        tau_cmd,
        k - loop.delay,
        loop.lead,
        loop.lead_on,
        loop.saturation,
        lim,
        loop.actuators,
        loop.lag_a,
        loop.rate_on,
        loop.rate_step,
        prev,
        tau[k],
    )


@njit(cache=True, inline="always")
def deliver(extra: PluginRec, k: int, dt: float, tk: F, params: F, state: F, out: F) -> F:
    """The force the plant receives at step k from the actuators' output ``tk``: a plug-in
    setting's stage (``extra.fn``, ``sim_core.loop_settings.ForceStage``, with this run's or
    lane's ``params``, ``state`` and ``out``) when the run has one, else ``tk`` itself."""
    if not extra.on:
        return tk
    extra.fn(k, dt, params, tk, state, out)
    return out


@njit(cache=True, inline="always")
def _plant(x: F, tau: F, df: F, prm: F, cur: F, has_cur: bool, xdot: F, ws: WorkRec) -> None:
    """The plant's derivative: still water (the SDC form), or in a current."""
    g6, nu, nc = ws.vecs[V_G6], ws.vecs[V_NU], ws.vecs[V_NC]
    if has_cur:
        derivative_current(x, tau, df, prm, cur, xdot, g6, nu, nc, ws.m6, ws.m3)
    else:
        derivative(x, tau, df, prm, xdot, g6, nu, ws.m6, ws.m3)


@njit(cache=True, inline="always")
def plant(
    xk: F, tk: F, k: int, df: F, dt: float, prm: F, cur: F, has_cur: bool, x_next: F, ws: WorkRec
) -> bool:
    """One RK4 step of the plant (parameters ``prm``) with tau held and Delta_f at the stage
    times (the half-step grid), into ``x_next``; False (x_next untouched) if a stage reaches
    the Euler singularity."""
    n = 12
    coslim = prm[P_COSLIM]
    vecs = ws.vecs
    xs = vecs[V_XS]
    k1, k2, k3, k4 = vecs[V_K1], vecs[V_K2], vecs[V_K3], vecs[V_K4]
    _plant(xk, tk, df[2 * k], prm, cur, has_cur, k1, ws)
    for i in range(n):
        xs[i] = xk[i] + 0.5 * dt * k1[i]
    if not ok_pitch(xs[8], coslim):
        return False
    _plant(xs, tk, df[2 * k + 1], prm, cur, has_cur, k2, ws)
    for i in range(n):
        xs[i] = xk[i] + 0.5 * dt * k2[i]
    if not ok_pitch(xs[8], coslim):
        return False
    _plant(xs, tk, df[2 * k + 1], prm, cur, has_cur, k3, ws)
    for i in range(n):
        xs[i] = xk[i] + dt * k3[i]
    if not ok_pitch(xs[8], coslim):
        return False
    _plant(xs, tk, df[2 * k + 2], prm, cur, has_cur, k4, ws)
    for i in range(n):
        x_next[i] = xk[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return True
