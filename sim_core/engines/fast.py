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
from sim_core.engines import _lanes as KL  # noqa: N812
from sim_core.engines._command import divergence_code, divergence_reason
from sim_core.engines._loop import run as run_kernel
from sim_core.engines._packing import vehicle_vector
from sim_core.engines._records import (
    EstimatorRec,
    LaneRec,
    LaneWorkRec,
    LawRec,
    LoopRec,
    PluginRec,
    SolverRec,
    TrajectoryRec,
    VehicleRec,
    WorkRec,
)
from sim_core.engines._stages import feedforward_table
from sim_core.errors import EulerSingularityError, RiccatiError, ScenarioError
from sim_core.estimators import Estimator
from sim_core.gains import Gains
from sim_core.loop_settings import LOOP_SETTINGS, PASS_THROUGH
from sim_core.riccati import solve_care
from sim_core.scenarios import DISTURBANCE_AMPLITUDE, DISTURBANCE_FREQUENCY, Scenario
from sim_core.vehicle import Vehicle

Array = NDArray[np.float64]

#: Relative CARE residual a warm-started solution must reach. SciPy's own solutions sit at
#: 1e-15..1e-14 on the paper's cases. Measured on the 60 s spiral with the paper's gains:
#: 1e-8 leaves the trajectory 1.1e-6 from the reference's, 1e-10 leaves 4e-9, 1e-12 6e-11.
DEFAULT_TOL = 1e-10

#: Newton-Kleinman iterations per step before handing the step back for a full solve.
DEFAULT_MAX_ITER = 8


@dataclass(frozen=True)
class Solver:
    """How the fast engine solves each step's Riccati equation.

    ``tol`` is the relative CARE residual a warm-started solution must reach, ``max_iter``
    the Newton-Kleinman iterations per step before the step is handed back for a full
    solve; ``extrapolate`` and ``chord`` switch the two warm-start refinements (for
    benchmarks)."""

    tol: float = DEFAULT_TOL
    max_iter: int = DEFAULT_MAX_ITER
    extrapolate: bool = True
    chord: bool = True

    def record(self) -> SolverRec:
        """The kernels' record of these settings."""
        return SolverRec(float(self.tol), int(self.max_iter), self.extrapolate, self.chord)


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

    @classmethod
    def of(cls, s: NDArray[np.int64], full: int) -> FastStats:
        """From a kernel's statistics row and the full solves counted in Python."""
        return cls(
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
    """The kernels' divergence check (``_command.divergence_code``, without the pitch test,
    which the model's own solve makes), for the steps Python solves before the kernel runs."""
    code = divergence_code(x, z, bound, -1.0)
    return None if code < 0 else code


def plugin_record(scenarios: Sequence[Scenario], lanes: bool) -> PluginRec:
    """The loops' record of the plug-in stage the scenarios fly (``LoopRec.extra``; the
    lanes share one stage, each with its own params and memory; ``lanes``: a lane axis
    first). The fast engine flies at most one plug-in stage in a run; the reference engine
    any number (a one-line error here, not a silent choice)."""
    active = [sc.plugin_stages() for sc in scenarios]
    names = {tuple(s.name for s, _ in a) for a in active}
    if len(names) > 1:
        raise ValueError("lockstep lanes must share the plug-in settings they set")
    first = active[0]
    if len(first) > 1:
        raise ScenarioError(
            f"the fast engine flies one plug-in setting's stage in a run, not "
            f"{len(first)} ({', '.join(s.name for s, _ in first)}): use the reference engine"
        )
    stage = first[0][0].stage if first else PASS_THROUGH
    assert stage is not None
    rows = [a[0][1] if a else np.zeros(1) for a in active]
    params = np.ascontiguousarray(np.stack(rows)) if lanes else rows[0]
    n = max(stage.n_state, 1)
    shape: tuple[int, ...] = (len(scenarios), n) if lanes else (n,)
    out: tuple[int, ...] = (len(scenarios), 6) if lanes else (6,)
    return PluginRec(bool(first), stage.compiled(), params, np.zeros(shape), np.zeros(out))


def loop_record(
    scenario: Scenario, noisy: bool, lanes: Sequence[Scenario] | None = None
) -> LoopRec:
    """The kernels' record of a scenario's loop: horizon, step, bound, sensing (``noisy``:
    its sensor errors are not all zero), actuators, the plug-in stage (of each of ``lanes``
    for the lockstep loop)."""
    rate_on = scenario.thruster_rate_limit is not None
    lat, lead = scenario.sensor_latency_steps(), scenario.lead_steps()
    return LoopRec(
        n_steps=scenario.n_steps,
        dt=scenario.dt,
        bound=float(scenario.divergence_bound),
        noisy=noisy,
        suite=scenario.sensor_suite is not None,
        lat=lat,
        delay=scenario.delay_steps,
        saturation=scenario.saturation,
        actuators=scenario.has_actuator_dynamics,
        lag_a=realism.lag_coefficients(scenario.dt, scenario.thruster_lag),
        rate_on=rate_on,
        rate_step=np.array(scenario.thruster_rate_limit) * scenario.dt if rate_on else np.zeros(6),
        lead_on=bool(np.any(lead != 0.0)),
        lead=lead,
        ahead=scenario.ahead_steps,
        hold=scenario.solve_steps,
        extra=plugin_record([scenario] if lanes is None else lanes, lanes is not None),
        thr=scenario.packed_thrusters(),
    )


def law_record(gains: Gains, scenario: Scenario, vehicle: Vehicle, z: Array) -> LawRec:
    """The kernels' record of the control law (with the feedforward's table along ``z`` for
    the controller's model ``vehicle`` when the law has a share of it)."""
    share = float(scenario.feedforward)
    ff = np.zeros((1, 6))
    if share > 0.0:
        ff = np.empty((len(z), 6))
        feedforward_table(
            np.ascontiguousarray(z), scenario.reference_acceleration(z), vehicle_vector(vehicle), ff
        )
    return LawRec(np.array(gains.q), np.array(gains.r), scenario.disturbance_known, share, ff)


def estimator_record(stage: Estimator, lanes: int | None = None) -> EstimatorRec:
    """The loops' record of an estimate stage, at its start (no step estimated)."""
    done = np.full(1 if lanes is None else lanes, -1, dtype=np.int64)
    return EstimatorRec(stage.compiled(), stage.initial_state(lanes), stage.params_array(), done)


def _estimated(
    stage: Estimator, k: int, dt: float, y: Array, cmd: Array, mem: tuple[Array, Array, Array]
) -> Array:
    """The estimate of step k for a full solve in Python (``mem``: the stage's state, its
    done mark and the estimate's row): the loop's, or, when no loop has made it yet (the
    first step), made here by the stage's Python function, once."""
    state, done, out = mem
    if done[0] < k:
        stage.step(k, dt, y, cmd, state, stage.params_array(), out)
        done[0] = k
    return out


def _thrusts(loop: LoopRec, thrust: Array, thrust_cmd: Array) -> dict[str, Array | None]:
    """The run's thrust arrays for its ``EngineRun`` (None on the box)."""
    on = loop.thr[0] > 0
    return {"thrust": thrust if on else None, "thrust_cmd": thrust_cmd if on else None}


def _thruster_count(scenario: Scenario) -> int:
    """The thrusters the loop flies (0 on the box)."""
    units = scenario.thrusters()
    return 0 if units is None else len(units.units)


def _scalar_records(
    scenario: Scenario, vehicle: Vehicle, z: Array, df: Array | None
) -> tuple[VehicleRec, LoopRec, TrajectoryRec]:
    """The scalar loop's records of one run (its trajectory arrays allocated, x[0] set)."""
    n = scenario.n_steps
    plant = scenario.plant_vehicle(vehicle)
    prm = vehicle_vector(vehicle)
    veh = VehicleRec(
        prm,
        prm if plant is vehicle else vehicle_vector(plant),
        np.array(scenario.current, dtype=np.float64),
        scenario.has_current,
    )
    meas = scenario.measurement_errors()
    x = np.empty((n + 1, 12))
    x[0] = scenario.initial_state()
    nt = _thruster_count(scenario)
    traj = TrajectoryRec(
        x,
        z,
        disturbance_half_steps(scenario) if df is None else df,
        np.empty((n + 1, 6)),
        np.empty((n + 1, 6)),
        np.zeros((1, 12)) if meas is None else meas,
        np.empty((n + 1, 12)),
        np.zeros((n + 1, nt) if nt else (1, 1)),
        np.zeros((n + 1, nt) if nt else (1, 1)),
    )
    return veh, loop_record(scenario, meas is not None), traj


def run_fast(
    scenario: Scenario,
    gains: Gains,
    vehicle: Vehicle,
    z: Array,
    *,
    estimator: Estimator | None = None,
    df: Array | None = None,
    solver: Solver = Solver(),  # frozen: one shared default is safe
    workspace: K.Workspace | None = None,
    checkpoints: Sequence[int] = (),
    on_checkpoint: Callable[[int, Array, Array], bool] | None = None,
    max_fallbacks: int | None = None,
) -> EngineRun:
    """Run the closed loop in the kernel; same semantics as the reference engine's loop.

    ``estimator`` is the estimate stage (default: the controller is given what the sensors
    report). ``solver`` sets the warm-started Riccati solve; ``workspace`` lets a batch
    reuse one set of scratch arrays. At each step index in ``checkpoints`` the loop pauses and calls
    ``on_checkpoint(k, x[:k+1], tau[:k])``; a False answer stops the run there
    (``stopped``), for pruning a hopeless candidate early. ``max_fallbacks`` (default: no
    limit) ends a run as diverged once more steps than that needed a full solve: it happens
    when the closed loop moves so much within one 10 ms step that each step's solution is
    far from the last, which is a sampled-data controller too stiff for its control period.
    A tuner uses it to spend seconds, not minutes, on those.
    """
    n = scenario.n_steps
    veh, loop, traj = _scalar_records(scenario, vehicle, z, df)
    meas = traj.meas if loop.noisy else None
    law = law_record(gains, scenario, vehicle, z)
    x = traj.x
    stage = estimator or scenario.estimator_stage(vehicle)
    est = estimator_record(stage)
    # (P, P_prev, stats, the chord's state kept across the kernel's pauses)
    sol = (np.zeros((12, 12)), np.zeros((12, 12)), np.zeros(K.N_STATS, dtype=np.int64), np.zeros(2))
    ws = WorkRec(*(workspace if workspace is not None else K.Workspace()).arrays())
    stops = sorted({int(c) for c in checkpoints if 0 < int(c) <= n}) if checkpoints else []
    start = time.perf_counter()
    full, reason, last, stopped = 0, None, n, False
    k = 0
    solve_here = True  # the first step has no previous solution to start from
    while True:
        code: int | None = None
        if solve_here:
            code = _divergence_code(x[k], z[k], loop.bound)
            if code is None:
                try:
                    y = scenario.measured(x, k, meas)
                    mem = (est.state, est.done, traj.x_est[k])
                    A, B = vehicle.sdc(_estimated(stage, k, loop.dt, y, traj.tau_cmd, mem))
                    sol[0][:] = solve_care(A, B, gains.Q, gains.R)
                except (RiccatiError, EulerSingularityError) as exc:
                    reason, last = f"{type(exc).__name__}: {exc}", k - 1
                    break
                full += 1
        if code is None:
            k_stop = next((c for c in stops if c > k), n + 1)
            code, k = run_kernel(
                k,
                k_stop,
                solve_here,
                min(k, 2),
                veh,
                law,
                solver.record(),
                loop,
                traj,
                sol,
                est,
                ws,
            )
        if code == K.DONE:
            break
        if code == K.NEED_SOLVE:
            solve_here = True  # the kernel handed step k back
            if max_fallbacks is not None and full > max_fallbacks:
                reason, last = _too_stiff(full, k), k - 1
                break
            continue
        if code == K.PAUSED:
            assert on_checkpoint is not None
            if not on_checkpoint(k, x[: k + 1], traj.tau[:k]):
                stopped, last = True, k - 1
                break
            solve_here = False
            continue
        reason, last = divergence_reason(code, x[k], z[k], loop.bound), k - 1
        break
    return EngineRun(
        x=x,
        tau=traj.tau,
        tau_cmd=traj.tau_cmd,
        last=last,
        reason=reason,
        elapsed_s=time.perf_counter() - start,
        stopped=stopped,
        stats=FastStats.of(sol[2], full).to_dict(),
        x_est=traj.x_est,
        **_thrusts(loop, traj.thrust, traj.thrust_cmd),
    )


def _too_stiff(full: int, k: int) -> str:
    return (
        f"too stiff: {full} of {k} steps needed a full Riccati solve (the closed "
        "loop changes faster than the control period can follow)"
    )


#: Settings the lanes of one lockstep group must share: the run's own, and every loop
#: setting a condition does not vary (``LoopSetting.per_condition``: the plant, the noise
#: draw and the current may differ from lane to lane).
_SHARED = (
    "n_steps",
    "dt",
    "saturation",
    "disturbance",
    "disturbance_known",
    "divergence_bound",
    "vehicle",
    "start",
    *(s.attr for s in LOOP_SETTINGS if not s.per_condition and not s.plugin),
)
#: The plug-in settings the lanes must share (their values in ``Scenario.plugin_settings``).
_SHARED_PLUGINS = tuple(s for s in LOOP_SETTINGS if s.plugin and not s.per_condition)


def _check_lanes(scenarios: Sequence[Scenario]) -> list[Array | None]:
    """The lanes' sensor errors, after checking that the lanes may fly in lockstep."""
    first = scenarios[0]
    for sc in scenarios[1:]:
        for attr in _SHARED:
            if getattr(sc, attr) != getattr(first, attr):
                raise ValueError(f"lockstep lanes must share {attr}")
        for s in _SHARED_PLUGINS:
            if sc.setting_value(s) != first.setting_value(s):
                raise ValueError(f"lockstep lanes must share {s.name}")
    meas_list = [sc.measurement_errors() for sc in scenarios]
    if any((m is not None) != (meas_list[0] is not None) for m in meas_list):
        raise ValueError("lockstep lanes must all have sensor noise or none")
    return meas_list


@dataclass
class _Group:
    """One lockstep group's records and arrays, and what Python keeps of its lanes."""

    scenarios: list[Scenario]
    used: int
    veh: VehicleRec
    law: LawRec
    loop: LoopRec
    traj: TrajectoryRec
    sol: tuple[Array, Array, Array, NDArray[np.int64]]
    lanes: LaneRec
    stage: Estimator
    est: EstimatorRec
    full: NDArray[np.int64]
    reasons: list[str | None]

    @classmethod
    def make(
        cls,
        scenarios: list[Scenario],
        used: int,
        gains: Gains,
        vehicle: Vehicle,
        z: Array,
        df: Array | None,
        max_fallbacks: int | None,
        stage: Estimator,
    ) -> _Group:
        """The group's records for ``scenarios`` (padded to its width; the first ``used`` real)."""
        meas_list = _check_lanes(scenarios)
        first, L = scenarios[0], len(scenarios)
        n = first.n_steps
        noisy = meas_list[0] is not None
        meas = (
            np.ascontiguousarray(np.stack([m for m in meas_list if m is not None]))
            if noisy
            else np.zeros((L, 1, 12))
        )
        veh = VehicleRec(
            vehicle_vector(vehicle),
            np.stack([vehicle_vector(sc.plant_vehicle(vehicle)) for sc in scenarios]),
            np.array([sc.current for sc in scenarios], dtype=np.float64).reshape(L, 3),
            np.array([sc.has_current for sc in scenarios], dtype=np.uint8),
        )
        x = np.empty((L, n + 1, 12))
        for lane, sc in enumerate(scenarios):
            x[lane, 0] = sc.initial_state()
        nt = _thruster_count(first)
        traj = TrajectoryRec(
            x,
            z,
            disturbance_half_steps(first) if df is None else df,
            np.empty((L, n + 1, 6)),
            np.empty((L, n + 1, 6)),
            meas,
            np.empty((L, n + 1, 12)),
            np.zeros((L, n + 1, nt) if nt else (L, 1, 1)),
            np.zeros((L, n + 1, nt) if nt else (L, 1, 1)),
        )
        done = np.full(L, KL.RUNNING, dtype=np.int64)
        done[used:] = K.DONE
        lanes = LaneRec(
            done=done,
            end=np.zeros(L, dtype=np.int64),
            skip=np.zeros(L, dtype=np.uint8),
            need=np.ones(L, dtype=np.uint8),  # every lane starts with a full solve
            cstate=np.zeros(3),
            shared=np.zeros(3, dtype=np.int64),  # Schur forms, group iterations, own Newton
            hard=np.zeros(L, dtype=np.int64),  # full solves and steps solved alone
            limit=-1 if max_fallbacks is None else max_fallbacks,
        )
        P = [np.zeros((12, 12, L)) for _ in range(3)]
        sol = (P[0], P[1], P[2], np.zeros((L, K.N_STATS), dtype=np.int64))
        return cls(
            scenarios,
            used,
            veh,
            law_record(gains, first, vehicle, z),
            loop_record(first, noisy, scenarios),
            traj,
            sol,
            lanes,
            stage,
            estimator_record(stage, L),
            np.zeros(L, dtype=np.int64),
            [None] * L,
        )

    def solve_handed_back(self, k: int, gains: Gains, vehicle: Vehicle) -> None:
        """A full solve at x[k] of every lane the kernel handed back (all at the start)."""
        lanes, x, z = self.lanes, self.traj.x, self.traj.z
        done = lanes.done
        for lane in (int(i) for i in np.flatnonzero(lanes.need)):
            if done[lane] != KL.RUNNING:
                continue
            if lanes.limit >= 0 and lanes.hard[lane] > lanes.limit:
                done[lane], lanes.end[lane] = KL.TOO_STIFF, k
                continue
            code = _divergence_code(x[lane, k], z[k], self.loop.bound)
            if code is not None:
                done[lane], lanes.end[lane] = code, k
                continue
            try:
                tr, est = self.traj, self.est
                meas = tr.meas[lane] if self.loop.noisy else None
                y = self.scenarios[0].measured(x[lane], k, meas)
                mem = (est.state[lane], est.done[lane : lane + 1], tr.x_est[lane, k])
                y = _estimated(self.stage, k, self.loop.dt, y, tr.tau_cmd[lane], mem)
                A, B = vehicle.sdc(y)
                self.sol[0][:, :, lane] = solve_care(A, B, gains.Q, gains.R)
            except (RiccatiError, EulerSingularityError) as exc:
                self.reasons[lane] = f"{type(exc).__name__}: {exc}"
                done[lane], lanes.end[lane] = K.NEED_SOLVE, k
                continue
            self.full[lane] += 1
            lanes.hard[lane] += 1
            lanes.skip[lane] = 1
        lanes.need[:] = 0

    def lane_run(self, lane: int, k_now: int | None, stopped: bool, elapsed: float) -> EngineRun:
        """Lane ``lane``'s run: final, or as it stands at a pause at step ``k_now``."""
        n, lanes, x, z = self.loop.n_steps, self.lanes, self.traj.x, self.traj.z
        c, e = int(lanes.done[lane]), int(lanes.end[lane])
        halted = False
        if c == KL.RUNNING:  # paused, or stopped there: its steps so far
            assert k_now is not None
            reason, last, halted = None, k_now - 1, stopped
        elif c == K.DONE:
            reason, last = None, n
        elif c == KL.TOO_STIFF:
            reason = (
                f"too stiff: {lanes.hard[lane]} of {e} steps needed a full Riccati solve or "
                "Newton steps of their own (the closed loop changes faster than the control "
                "period can follow)"
            )
            last = e - 1
        elif self.reasons[lane] is not None:
            reason, last = self.reasons[lane], e - 1
        else:
            xe, ze = x[lane, min(e, n)], z[min(e, n)]
            reason, last = divergence_reason(c, xe, ze, self.loop.bound), e - 1
        sh = lanes.shared
        return EngineRun(
            x=x[lane],
            tau=self.traj.tau[lane],
            tau_cmd=self.traj.tau_cmd[lane],
            last=last,
            reason=reason,
            elapsed_s=elapsed / self.used,
            stopped=halted,
            x_est=self.traj.x_est[lane],
            **_thrusts(self.loop, self.traj.thrust[lane], self.traj.thrust_cmd[lane]),
            stats=FastStats.of(self.sol[3][lane], int(self.full[lane])).to_dict()
            | {
                "group_lanes": self.used,
                "group_schur_factorizations": int(sh[0]),
                "group_iterations": int(sh[1]),
                "group_own_newton": int(sh[2]),
            },
        )

    def lane_runs(self, k_now: int | None, stopped: bool, start: float) -> list[EngineRun]:
        """Every real lane's run (``lane_run``)."""
        elapsed = time.perf_counter() - start
        return [self.lane_run(lane, k_now, stopped, elapsed) for lane in range(self.used)]


def run_fast_lanes(
    scenarios: Sequence[Scenario],
    gains: Gains,
    vehicle: Vehicle,
    z: Array,
    *,
    estimator: Estimator | None = None,
    df: Array | None = None,
    solver: Solver = Solver(),  # frozen: one shared default is safe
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
    step with Newton steps of their own). Groups hold 16 or 8 conditions
    (``_lanes.group_sizes``); more run as several groups, fewer are padded.

    At each step index in ``checkpoints`` a group pauses and calls ``on_checkpoint(k, runs)``
    with its lanes' runs so far (a running lane's ``last`` is k - 1; an ended lane's run is
    final); a False answer stops the group there (its running lanes get ``stopped``). A
    robust trial uses it to prune a candidate without flying its conditions to the end.
    With ``halt_on_failure`` a group stops as soon as one of its lanes has ended early
    (diverged, too stiff, a failed solve): its running lanes get ``stopped``, as a robust
    trial fails on any condition's failure.
    """
    if not scenarios:
        return []
    groups = KL.group_sizes(len(scenarios))
    if len(groups) > 1:  # groups one after the other
        out: list[EngineRun] = []
        i = 0
        for used, _ in groups:
            out += run_fast_lanes(
                scenarios[i : i + used],
                gains,
                vehicle,
                z,
                estimator=estimator,
                df=df,
                solver=solver,
                max_fallbacks=max_fallbacks,
                checkpoints=checkpoints,
                on_checkpoint=on_checkpoint,
                halt_on_failure=halt_on_failure,
            )
            i += used
        return out
    used, width = groups[0]
    # Padding: lanes beyond the conditions given are ended before they start.
    padded = list(scenarios) + [scenarios[0]] * (width - used)
    stage = estimator or padded[0].estimator_stage(vehicle)
    g = _Group.make(padded, used, gains, vehicle, z, df, max_fallbacks, stage)
    lws = KL.LaneWorkspace(width)
    lrec = LaneWorkRec(lws.m, lws.g6, lws.v, lws.s, lws.flags, KL.width_token(width))
    ws = WorkRec(*lws.scalar.arrays())
    n = g.loop.n_steps
    stops = sorted({int(c) for c in checkpoints if 0 < int(c) <= n}) if on_checkpoint else []
    stopped_at: int | None = None
    start = time.perf_counter()
    k = 0
    while True:
        g.solve_handed_back(k, gains, vehicle)
        k_stop = next((c for c in stops if c > k), n + 1)
        code, k = KL.run_lanes(
            k,
            k_stop,
            halt_on_failure,
            g.veh,
            g.law,
            solver.record(),
            g.loop,
            g.traj,
            g.sol,
            g.est,
            g.lanes,
            (lrec, ws),
        )
        if code == K.DONE:
            break
        if code == KL.HALTED:
            stopped_at = k
            break
        if code == K.PAUSED:
            assert on_checkpoint is not None
            if not on_checkpoint(k, g.lane_runs(k, False, start)):
                stopped_at = k
                break
    return g.lane_runs(stopped_at, stopped_at is not None, start)
