"""The scalar compiled closed loop: one condition, its Riccati equation warm-started from
the last step's solution (``_kernels.riccati_step``), the step's stages from ``_stages``."""

from __future__ import annotations

from numba import njit

from sim_core.engines._command import EULER, ok_pitch
from sim_core.engines._kernels import (
    DONE,
    I64,
    M_A,
    M_E,
    M_PP2,
    NEED_SOLVE,
    P_COSLIM,
    PAUSED,
    V_YM,
    W_AETA,
    W_BV,
    W_G,
    F,
    riccati_step,
)
from sim_core.engines._records import (
    EstimatorRec,
    LawRec,
    LoopRec,
    SolverRec,
    TrajectoryRec,
    VehicleRec,
    WorkRec,
)
from sim_core.engines._stages import (
    actuate,
    check,
    control,
    deliver,
    estimate,
    plant,
    sdc,
    sense,
)


@njit(cache=True, inline="always")
def _into_system(Aeta: F, G: F, A: F, E: F) -> None:
    """A's rate rows and E = B R^-1 B^T from the SDC model (``_stages.sdc``)."""
    for i in range(6):
        for j in range(6):
            A[2 * i + 1, 2 * j + 1] = Aeta[i, j]
            E[2 * i + 1, 2 * j + 1] = G[i, j]


# nogil: the GIL is released so a caller may run several loops on threads; the tuner and the
# service run trials in processes. Each call has its own workspace.
@njit(cache=True, nogil=True)
def run(
    k0: int,
    k_stop: int,
    fresh: bool,
    hist: int,
    veh: VehicleRec,
    law: LawRec,
    solver: SolverRec,
    loop: LoopRec,
    traj: TrajectoryRec,
    sol: tuple[F, F, I64, F],
    est: EstimatorRec,
    ws: WorkRec,
) -> tuple[int, int]:
    """Advance the closed loop from step k0; returns (code, k).

    ``sol`` is (P, P_prev, stats, chord_state), ``est`` the estimate stage. With
    ``fresh``, P already solves the Riccati equation at step k0 (the caller's full solve),
    and the step's estimate is in ``traj.x_est``; otherwise P is the previous
    step's solution and step k0 is warm-started too (``hist``: earlier solutions behind it,
    0-2). On NEED_SOLVE the caller solves at x[k] and calls again with k0 = k. At step
    ``k_stop`` (when k_stop > k0) the kernel returns PAUSED before touching that step, so a
    caller can look at the trajectory so far (a pruning checkpoint) and resume from k_stop.
    All of the realistic loop's settings off, the loop is the ideal one, operation for
    operation.
    """
    P, P_prev, stats, chord_state = sol
    x, z, df = traj.x, traj.z, traj.df
    coslim = veh.prm[P_COSLIM]
    A, E = ws.mats[M_A], ws.mats[M_E]
    Aeta, Bv, G = ws.m6[W_AETA], ws.m6[W_BV], ws.m6[W_G]
    P_prev2 = ws.mats[M_PP2]
    for i in range(12):
        for j in range(12):
            A[i, j] = 0.0
            E[i, j] = 0.0
    for i in range(6):
        A[2 * i, 2 * i + 1] = 1.0  # the kinematic rows never change
    # The chord's state carries over a pause (``chord_state``: a Schur form in hand, steps it
    # stays paused), so that a run paused at checkpoints is the uninterrupted run exactly;
    # after a hand-back to the full solve it starts afresh.
    have_schur = chord_state[0] > 0.5
    cstate = chord_state[1:2]
    for k in range(k0, loop.n_steps + 1):
        if k == k_stop and k != k0:
            chord_state[0] = 1.0 if have_schur else 0.0
            return PAUSED, k
        xk = x[k]
        code = check(xk, z[k], loop.bound, coslim)
        if code >= 0:
            return code, k
        yk = sense(x, k, traj.meas, loop, ws.vecs[V_YM])
        yk = estimate(est, k, loop.dt, yk, traj.tau_cmd, est.state, est.done, traj.x_est[k])
        if not ok_pitch(yk[8], coslim):
            return EULER, k
        sdc(yk, veh.prm, law.rd, Aeta, Bv, G, ws)
        _into_system(Aeta, G, A, E)
        # Between solves (``loop.hold`` > 1) P is held: the gains are re-formed from it below.
        if not (fresh and k == k0) and k % loop.hold == 0:
            system = (A, E, Aeta, G)
            status = riccati_step(
                P, P_prev, P_prev2, hist, system, law.qd, solver, have_schur, cstate, stats, ws
            )
            if status == 0:
                chord_state[0] = 0.0
                chord_state[1] = 0.0
                return NEED_SOLVE, k
            have_schur = status == 1
            hist = min(hist + 1, 2)
        j = min(k + loop.ahead, loop.n_steps)  # the step the estimate was predicted to
        ffk = law.ff[j if law.ff_share > 0.0 else 0]
        if not control(P, A, Bv, G, yk, z[j], df[2 * k], ffk, law, veh.prm, traj.tau_cmd[k], ws):
            return NEED_SOLVE, k
        actuate(traj.tau_cmd, traj.tau, k, loop, veh.prm, traj.thrust, traj.thrust_cmd)
        if k == loop.n_steps:
            break
        ex = loop.extra
        tk = deliver(ex, k, loop.dt, traj.tau[k], ex.params, ex.state, ex.out)
        if not plant(xk, tk, k, df, loop.dt, veh.prm_plant, veh.cur, veh.has_cur, x[k + 1], ws):
            return EULER, k + 1
    return DONE, loop.n_steps
