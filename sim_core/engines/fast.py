"""The fast engine: the compiled closed loop of ``_kernels`` with a full-solve fall-back.

The kernel warm-starts each step's Riccati solve from the last one. When that cannot be
trusted (the first step, a warm start that loses stability or stops converging, a singular
tracking matrix) the kernel hands the step back here, SciPy's Schur-method solver
(:func:`sim_core.riccati.solve_care`, the reference engine's) solves it from scratch, and
the kernel continues. Every hand-back is counted in :class:`FastStats`, so the engine never
silently differs from the reference.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_core import realism
from sim_core.engines import EngineRun
from sim_core.engines import _kernels as K  # noqa: N812  (K for kernels, as in the math)
from sim_core.errors import EulerSingularityError, RiccatiError
from sim_core.gains import Gains
from sim_core.riccati import solve_care
from sim_core.scenarios import DISTURBANCE_AMPLITUDE, DISTURBANCE_FREQUENCY, Scenario
from sim_core.vehicle import PITCH_LIMIT, Vehicle

Array = NDArray[np.float64]

#: Relative CARE residual a warm-started solution must reach. SciPy's own solutions sit at
#: 1e-15..1e-14 on the paper's cases. Measured on the 60 s spiral with the paper's gains:
#: 1e-8 leaves the trajectory 1.1e-6 from the reference's, 1e-10 leaves 4e-9, 1e-12 6e-11.
DEFAULT_TOL = 1e-10

#: Newton-Kleinman iterations per step before handing the step back for a full solve.
DEFAULT_MAX_ITER = 8


@dataclass(frozen=True)
class FastStats:
    """How the fast engine solved the Riccati equation over one run.

    Attributes
    ----------
    steps : int
        Steps whose Riccati equation the kernel tried to solve by warm start (all but the
        first); those it handed back are the fall-backs.
    full_solves : int
        Steps solved from scratch by SciPy (the first step included).
    fallbacks : int
        Of those, steps where the warm start failed (``full_solves`` minus the first step).
    accepted_guess : int
        Warm starts already within tolerance, with no iteration.
    iterations : int
        Newton-Kleinman iterations (one Lyapunov solve each) in all.
    max_iterations : int
        Most iterations one step needed.
    extrapolated : int
        Steps where an extrapolation from the last solutions (linear from two, quadratic from
        three) was a better start than the last solution itself.
    schur_factorizations : int
        Real Schur forms computed (LAPACK dgees): one per full Newton-Kleinman iteration.
    chord_iterations : int
        Simplified-Newton iterations that reused a recent Schur form instead.
    """

    steps: int
    full_solves: int
    fallbacks: int
    accepted_guess: int
    iterations: int
    max_iterations: int
    extrapolated: int
    schur_factorizations: int
    chord_iterations: int

    def to_dict(self) -> dict[str, int]:
        """Plain mapping for JSON."""
        return dict(self.__dict__)


def vehicle_vector(vehicle: Vehicle) -> Array:
    """Pack the model parameters in the layout the kernels read."""
    p = vehicle.params
    prm = np.zeros(K.N_PRM)
    prm[K.P_MASS : K.P_MASS + 6] = p.mass_diagonal
    prm[K.P_LIN : K.P_LIN + 6] = p.linear_damping
    prm[K.P_QUAD : K.P_QUAD + 6] = p.quadratic_damping
    prm[K.P_W] = p.weight
    prm[K.P_B] = p.buoyancy
    prm[K.P_RG : K.P_RG + 3] = p.r_g
    prm[K.P_RB : K.P_RB + 3] = p.r_b
    prm[K.P_TAUMAX : K.P_TAUMAX + 6] = p.tau_max
    prm[K.P_COSLIM] = math.cos(PITCH_LIMIT)
    prm[K.P_RBM : K.P_RBM + 6] = (p.m, p.m, p.m, *p.inertia)
    return prm


def disturbance_half_steps(scenario: Scenario) -> Array:
    """Delta_f on the half-step grid t = j dt / 2, j = 0 .. 2 n_steps, (2 n + 1, 6).

    ``Scenario.disturbance_at``'s arithmetic on the whole grid at once, with ``math.sin``
    (NumPy's vectorized sine may differ in the last bit), so the table is bit for bit what
    the reference engine computes step by step: 1.5 ms instead of 36 ms per 60 s run.
    """
    n = scenario.n_steps
    if not scenario.disturbance:
        return np.zeros((2 * n + 1, 6))
    t = np.arange(2 * n + 1, dtype=np.float64) * (0.5 * scenario.dt)
    s = np.array([math.sin(DISTURBANCE_FREQUENCY * float(tj)) for tj in t])
    a = np.array(DISTURBANCE_AMPLITUDE)
    return np.asarray(a + a * s[:, None])


def _divergence_code(x: Array, z: Array, bound: float) -> int | None:
    """The kernel's divergence test, for the steps Python solves before the kernel runs."""
    if not np.all(np.isfinite(x)):
        return K.NONFINITE
    if float(np.max(np.abs(z[0:6:2] - x[0:6:2]))) > bound:
        return K.BOUND
    return None


def _reason(code: int, x: Array, z: Array, bound: float) -> str:
    """The reference engine's wording for a kernel exit code."""
    if code == K.NONFINITE:
        return "non-finite state"
    if code == K.BOUND:
        err = float(np.max(np.abs(z[0:6:2] - x[0:6:2])))
        return f"position error {err:.3g} m exceeds the bound {bound:g} m"
    return (
        "EulerSingularityError: pitch within "
        f"{90.0 - math.degrees(PITCH_LIMIT):.1f} deg of the Euler singularity at +-90 deg"
    )


def run_fast(
    scenario: Scenario,
    gains: Gains,
    vehicle: Vehicle,
    z: Array,
    *,
    df: Array | None = None,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
    extrapolate: bool = True,
    chord: bool = True,
    workspace: K.Workspace | None = None,
    checkpoints: Sequence[int] = (),
    on_checkpoint: Callable[[int, Array, Array], bool] | None = None,
    max_fallbacks: int | None = None,
) -> EngineRun:
    """Run the closed loop in the kernel; same semantics as the reference engine's loop.

    ``extrapolate`` and ``chord`` switch the two warm-start refinements (for benchmarks);
    ``workspace`` lets a batch reuse one set of scratch arrays. At each step index in
    ``checkpoints`` the loop pauses and calls ``on_checkpoint(k, x[:k+1], tau[:k])``; a False
    answer stops the run there (``stopped``), for pruning a hopeless candidate early.
    ``max_fallbacks`` (default: no limit) ends a run as diverged once more steps than that
    needed a full solve: it happens when the closed loop moves so much within one 10 ms step
    that each step's solution is far from the last, which is a sampled-data controller too
    stiff for its control period. A tuner uses it to spend seconds, not minutes, on those.
    """
    n = scenario.n_steps
    dt = scenario.dt
    prm = vehicle_vector(vehicle)
    qd = np.array(gains.q)
    rd = np.array(gains.r)
    Q, R = gains.Q, gains.R
    if df is None:
        df = disturbance_half_steps(scenario)
    ws = (workspace if workspace is not None else K.Workspace()).arrays()
    # The realistic loop (all off: the kernel's ideal loop).
    plant = scenario.plant_vehicle(vehicle)
    prm_plant = prm if plant is vehicle else vehicle_vector(plant)
    meas = scenario.measurement_errors()
    noisy = meas is not None
    if meas is None:
        meas = np.zeros((1, 12))
    lag_a = realism.lag_coefficients(scenario.dt, scenario.thruster_lag)
    rate_on = scenario.thruster_rate_limit is not None
    rate = np.array(scenario.thruster_rate_limit) if rate_on else np.zeros(6)
    cur = np.array(scenario.current, dtype=np.float64)
    x = np.empty((n + 1, 12))
    tau = np.empty((n + 1, 6))
    tau_cmd = np.empty((n + 1, 6))
    x[0] = scenario.initial_state()
    P = np.zeros((12, 12))
    P_prev = np.zeros((12, 12))
    stats = np.zeros(K.N_STATS, dtype=np.int64)
    full = 0
    reason: str | None = None
    last = n
    start = time.perf_counter()
    bound = scenario.divergence_bound
    stops = sorted({int(c) for c in checkpoints if 0 < int(c) <= n}) if checkpoints else []
    stopped = False
    k = 0
    solve_here = True  # the first step has no previous solution to start from
    chord_state = np.zeros(2)  # the kernel's chord state, kept across its pauses
    while True:
        code: int | None = None
        if solve_here:
            code = _divergence_code(x[k], z[k], bound)
            if code is None:
                try:
                    A, B = vehicle.sdc(x[k] + meas[k] if noisy else x[k])
                    P[:] = solve_care(A, B, Q, R)
                except (RiccatiError, EulerSingularityError) as exc:
                    reason, last = f"{type(exc).__name__}: {exc}", k - 1
                    break
                full += 1
        if code is None:
            k_stop = next((c for c in stops if c > k), n + 1)
            code, k = K.run(
                k,
                k_stop,
                solve_here,
                n,
                dt,
                x,
                z,
                df,
                tau,
                tau_cmd,
                prm,
                qd,
                rd,
                P,
                P_prev,
                min(k, 2),
                scenario.saturation,
                scenario.disturbance_known,
                bound,
                tol,
                max_iter,
                extrapolate,
                chord,
                stats,
                chord_state,
                meas,
                noisy,
                scenario.delay_steps,
                lag_a,
                rate,
                scenario.has_actuator_dynamics,
                rate_on,
                prm_plant,
                cur,
                scenario.has_current,
                *ws,
            )
        if code == K.DONE:
            break
        if code == K.NEED_SOLVE:
            solve_here = True  # the kernel handed step k back
            if max_fallbacks is not None and full > max_fallbacks:
                reason = (
                    f"too stiff: {full} of {k} steps needed a full Riccati solve (the closed "
                    "loop changes faster than the control period can follow)"
                )
                last = k - 1
                break
            continue
        if code == K.PAUSED:
            assert on_checkpoint is not None
            if not on_checkpoint(k, x[: k + 1], tau[:k]):
                stopped, last = True, k - 1
                break
            solve_here = False
            continue
        reason, last = _reason(code, x[k], z[k], bound), k - 1
        break
    elapsed = time.perf_counter() - start
    s = stats
    fs = FastStats(
        steps=int(s[K.S_STEPS]),
        full_solves=full,
        fallbacks=max(full - 1, 0),
        accepted_guess=int(s[K.S_ACCEPT_GUESS]),
        iterations=int(s[K.S_ITERS]),
        max_iterations=int(s[K.S_MAX_ITERS]),
        extrapolated=int(s[K.S_EXTRAPOLATED]),
        schur_factorizations=int(s[K.S_SCHUR]),
        chord_iterations=int(s[K.S_CHORD]),
    )
    return EngineRun(
        x=x,
        tau=tau,
        tau_cmd=tau_cmd,
        last=last,
        reason=reason,
        elapsed_s=elapsed,
        stopped=stopped,
        stats=fs.to_dict(),
    )


#: Settings the lanes of one lockstep group must share (a condition varies the plant, the
#: noise draw and the current, never these).
_SHARED = (
    "n_steps",
    "dt",
    "delay_steps",
    "thruster_lag",
    "thruster_rate_limit",
    "saturation",
    "disturbance",
    "disturbance_known",
    "divergence_bound",
    "vehicle",
    "start",
)


def run_fast_lanes(
    scenarios: Sequence[Scenario],
    gains: Gains,
    vehicle: Vehicle,
    z: Array,
    *,
    df: Array | None = None,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
    max_fallbacks: int | None = None,
    checkpoints: Sequence[int] = (),
    on_checkpoint: Callable[[int, list[EngineRun]], bool] | None = None,
    halt_on_failure: bool = False,
) -> list[EngineRun]:
    """Run the closed loop of one candidate under several conditions at once (lockstep).

    ``scenarios`` are variants of one scenario that differ only in the plant, the sensor
    noise draw and the current (a robust study's conditions); each gets the run that
    ``run_fast`` would give it, up to the Riccati tolerance (the lanes share one Schur form,
    so their iterations differ from a lone run's: measured, the trajectories agree with the
    reference engine as closely as a lone run's do). Each run's ``elapsed_s`` is the group's
    time divided by the number of lanes; its ``stats`` are the lane's own counts plus the
    group's (``group_*``: lanes, shared Schur forms, shared iterations, lanes that finished a
    step with Newton steps of their own). Groups hold ``_lanes.LANES`` conditions; more run
    as several groups, fewer are padded.

    At each step index in ``checkpoints`` a group pauses and calls ``on_checkpoint(k, runs)``
    with its lanes' runs so far (a running lane's ``last`` is k - 1; an ended lane's run is
    final); a False answer stops the group there (its running lanes get ``stopped``). A
    robust trial uses it to prune a candidate without flying its conditions to the end.
    With ``halt_on_failure`` a group stops as soon as one of its lanes has ended early
    (diverged, too stiff, a failed solve): its running lanes get ``stopped``, as a robust
    trial fails on any condition's failure.
    """
    from sim_core.engines import _lanes as KL  # noqa: N812

    if not scenarios:
        return []
    if len(scenarios) > KL.LANES:  # groups of LANES, one after the other
        return [
            run
            for i in range(0, len(scenarios), KL.LANES)
            for run in run_fast_lanes(
                scenarios[i : i + KL.LANES],
                gains,
                vehicle,
                z,
                df=df,
                tol=tol,
                max_iter=max_iter,
                max_fallbacks=max_fallbacks,
                checkpoints=checkpoints,
                on_checkpoint=on_checkpoint,
                halt_on_failure=halt_on_failure,
            )
        ]
    used = len(scenarios)
    # Padding: lanes beyond the conditions given are ended before they start.
    scenarios = list(scenarios) + [scenarios[0]] * (KL.LANES - used)
    first = scenarios[0]
    for sc in scenarios[1:]:
        for attr in _SHARED:
            if getattr(sc, attr) != getattr(first, attr):
                raise ValueError(f"lockstep lanes must share {attr}")
    L = len(scenarios)
    n = first.n_steps
    dt = first.dt
    prm = vehicle_vector(vehicle)
    qd = np.array(gains.q)
    rd = np.array(gains.r)
    Q, R = gains.Q, gains.R
    if df is None:
        df = disturbance_half_steps(first)
    meas_list = [sc.measurement_errors() for sc in scenarios]
    noisy = meas_list[0] is not None
    if any((m is not None) != noisy for m in meas_list):
        raise ValueError("lockstep lanes must all have sensor noise or none")
    meas = (
        np.ascontiguousarray(np.stack([m for m in meas_list if m is not None]))
        if noisy
        else np.zeros((L, 1, 12))
    )
    prm_plant = np.stack([vehicle_vector(sc.plant_vehicle(vehicle)) for sc in scenarios])
    cur = np.array([sc.current for sc in scenarios], dtype=np.float64).reshape(L, 3)
    has_cur = np.array([sc.has_current for sc in scenarios], dtype=np.uint8)
    lag_a = realism.lag_coefficients(dt, first.thruster_lag)
    rate_on = first.thruster_rate_limit is not None
    rate = np.array(first.thruster_rate_limit) if rate_on else np.zeros(6)
    x = np.empty((L, n + 1, 12))
    tau = np.empty((L, n + 1, 6))
    tau_cmd = np.empty((L, n + 1, 6))
    for lane, sc in enumerate(scenarios):
        x[lane, 0] = sc.initial_state()
    P = np.zeros((12, 12, L))
    P_prev = np.zeros((12, 12, L))
    P_prev2 = np.zeros((12, 12, L))
    done = np.full(L, KL.RUNNING, dtype=np.int64)
    done[used:] = K.DONE
    end = np.zeros(L, dtype=np.int64)
    skip = np.zeros(L, dtype=np.uint8)
    need = np.ones(L, dtype=np.uint8)  # every lane starts with a full solve
    cstate = np.zeros(3)
    stats = np.zeros((L, K.N_STATS), dtype=np.int64)
    shared = np.zeros(3, dtype=np.int64)  # Schur forms, group iterations, own Newton
    full = np.zeros(L, dtype=np.int64)
    hard = np.zeros(L, dtype=np.int64)  # full solves and steps a lane Newton-solved alone
    limit = -1 if max_fallbacks is None else max_fallbacks
    reasons: list[str | None] = [None] * L
    ws = KL.LaneWorkspace()
    bound = first.divergence_bound

    def lane_run(lane: int, k_now: int | None, stopped: bool, elapsed: float) -> EngineRun:
        """Lane ``lane``'s run: final, or as it stands at a pause at step ``k_now``."""
        s = stats[lane]
        fs = FastStats(
            steps=int(s[K.S_STEPS]),
            full_solves=int(full[lane]),
            fallbacks=max(int(full[lane]) - 1, 0),
            accepted_guess=int(s[K.S_ACCEPT_GUESS]),
            iterations=int(s[K.S_ITERS]),
            max_iterations=int(s[K.S_MAX_ITERS]),
            extrapolated=int(s[K.S_EXTRAPOLATED]),
            schur_factorizations=int(s[K.S_SCHUR]),
            chord_iterations=int(s[K.S_CHORD]),
        )
        c, e = int(done[lane]), int(end[lane])
        halted = False
        if c == KL.RUNNING:  # paused, or stopped there: its steps so far
            assert k_now is not None
            reason, last, halted = None, k_now - 1, stopped
        elif c == K.DONE:
            reason, last = None, n
        elif c == KL.TOO_STIFF:
            reason, last = (
                (
                    f"too stiff: {hard[lane]} of {e} steps needed a full Riccati solve or Newton "
                    "steps of their own (the closed loop changes faster than the control period "
                    "can follow)"
                ),
                e - 1,
            )
        elif reasons[lane] is not None:
            reason, last = reasons[lane], e - 1
        else:
            reason, last = _reason(c, x[lane, min(e, n)], z[min(e, n)], bound), e - 1
        return EngineRun(
            x=x[lane],
            tau=tau[lane],
            tau_cmd=tau_cmd[lane],
            last=last,
            reason=reason,
            elapsed_s=elapsed / used,
            stopped=halted,
            stats=fs.to_dict()
            | {
                "group_lanes": used,
                "group_schur_factorizations": int(shared[0]),
                "group_iterations": int(shared[1]),
                "group_own_newton": int(shared[2]),
            },
        )

    def lane_runs(k_now: int | None, stopped: bool) -> list[EngineRun]:
        """Every lane's run (``lane_run``)."""
        elapsed = time.perf_counter() - start
        return [lane_run(lane, k_now, stopped, elapsed) for lane in range(used)]

    stops = sorted({int(c) for c in checkpoints if 0 < int(c) <= n}) if on_checkpoint else []
    stopped_at: int | None = None
    start = time.perf_counter()
    k = 0
    while True:
        # The lanes the kernel handed back (all of them at the start): a full solve at x[k].
        for lane in (int(i) for i in np.flatnonzero(need)):
            if done[lane] != KL.RUNNING:
                continue
            if limit >= 0 and hard[lane] > limit:
                done[lane], end[lane] = KL.TOO_STIFF, k
                continue
            code = _divergence_code(x[lane, k], z[k], bound)
            if code is not None:
                done[lane], end[lane] = code, k
                continue
            try:
                y = x[lane, k] + meas[lane, k] if noisy else x[lane, k]
                A, B = vehicle.sdc(y)
                P[:, :, lane] = solve_care(A, B, Q, R)
            except (RiccatiError, EulerSingularityError) as exc:
                reasons[lane] = f"{type(exc).__name__}: {exc}"
                done[lane], end[lane] = K.NEED_SOLVE, k
                continue
            full[lane] += 1
            hard[lane] += 1
            skip[lane] = 1
        need[:] = 0
        code, k = KL.run_lanes(
            k,
            next((c for c in stops if c > k), n + 1),
            halt_on_failure,
            n,
            dt,
            x,
            z,
            df,
            tau,
            tau_cmd,
            prm,
            qd,
            rd,
            P,
            P_prev,
            P_prev2,
            first.saturation,
            first.disturbance_known,
            bound,
            tol,
            max_iter,
            True,
            meas,
            noisy,
            first.delay_steps,
            lag_a,
            rate,
            first.has_actuator_dynamics,
            rate_on,
            prm_plant,
            cur,
            has_cur,
            done,
            end,
            skip,
            need,
            cstate,
            stats,
            shared,
            hard,
            limit,
            ws.m,
            ws.g6,
            ws.v,
            ws.s,
            ws.flags,
            *ws.scalar.arrays(),
        )
        if code == K.DONE:
            break
        if code == KL.HALTED:
            stopped_at = k
            break
        if code == K.PAUSED:
            assert on_checkpoint is not None
            if not on_checkpoint(k, lane_runs(k, False)):
                stopped_at = k
                break

    return lane_runs(stopped_at, stopped_at is not None)
