"""Closed-loop simulation: RK4 with the SDRE control held over each step.

Two engines compute the same thing:

- ``reference``: SciPy's full Riccati solve at every step on the numpy model, kept
  straightforward so that it serves as the oracle for the fast engine;
- ``fast`` (default): the compiled loop of :mod:`sim_core.engines.fast`, warm-started
  Newton-Kleinman Riccati solves with a fall-back to the full solve.

Both engines return one :class:`sim_core.engines.EngineRun`, which :func:`_assemble` turns
into a :class:`SimulationResult`. :func:`simulate_batch` evaluates many gain candidates on one
scenario, sharing the reference trajectory, the disturbance samples and the kernels' scratch
arrays, on one or several processes.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
from numpy.typing import NDArray

from sim_core import realism
from sim_core.controller import SDREController, saturate
from sim_core.engines import ENGINES, EngineRun
from sim_core.errors import EulerSingularityError, ModelInputError, RiccatiError
from sim_core.estimators import Estimator
from sim_core.gains import Gains
from sim_core.loop_settings import ForceStage
from sim_core.metrics import compute_metrics, thruster_metrics
from sim_core.result import SimulationResult
from sim_core.scenarios import Scenario
from sim_core.thrusters import Thrusters
from sim_core.vehicle import Vehicle

Array = NDArray[np.float64]

#: Step-indexed checkpoint hook of the engines: (k, x[:k+1], tau[:k]) -> go on?
Checkpoint = Callable[[int, NDArray[np.float64], NDArray[np.float64]], bool]


def rk4_step(
    vehicle: Vehicle,
    scenario: Scenario,
    t: float,
    x: Array,
    tau: Array,
    dt: float,
    current: Array | None = None,
) -> Array:
    """One RK4 step of the plant with tau held; Delta_f is evaluated at the stage times."""
    d = scenario.disturbance_at

    def f(xs: Array, ts: float) -> Array:
        return vehicle.derivative(xs, tau, d(ts), current)

    k1 = f(x, t)
    k2 = f(x + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = f(x + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = f(x + dt * k3, t + dt)
    return np.asarray(x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


def _divergence(x: Array, z: Array, bound: float) -> str | None:
    """Why the run ends at state ``x`` (non-finite, past the bound), or None: the check both
    engines make (``engines._command``; the pitch test is the model's own, raised by it)."""
    from sim_core.engines._command import divergence_code, divergence_reason

    code = divergence_code(x, z, bound, -1.0)
    return None if code < 0 else divergence_reason(code, x, z, bound)


def _plugin_stages(scenario: Scenario) -> list[tuple[ForceStage, Array, Array]]:
    """The plug-in settings' stages the scenario sets (``sim_core.loop_settings.ForceStage``),
    in the table's order, each with its params and its memory (zeros at the start)."""
    return [
        (s.stage, params, np.zeros(max(s.stage.n_state, 1)))
        for s, params in scenario.plugin_stages()
        if s.stage is not None
    ]


def _delivered(
    stages: list[tuple[ForceStage, Array, Array]], k: int, dt: float, tk: Array
) -> Array:
    """The force the plant receives at step k from the actuators' output ``tk``: each plug-in
    stage in turn (the compiled loops' ``_stages.deliver``)."""
    for stage, params, state in stages:
        out = np.empty(6)
        stage.step(k, dt, params, tk.copy(), state, out)
        tk = out
    return tk


class _ReferenceThrusters:
    """The reference engine's thrusters: the allocation of ``engines._allocation`` (checked
    against SciPy by its own tests), then each thruster's dead band or curve, lag and rate
    limit and the configuration matrix, written apart from ``engines._command.thruster_path``
    on purpose (this loop is the oracle the compiled one is checked against)."""

    def __init__(self, units: Thrusters, allocation: str, dt: float, n: int) -> None:
        self.thrust = np.zeros((n + 1, len(units.units)))
        self.demand = np.zeros((n + 1, len(units.units)))
        self.B = units.matrix
        self.pinv = np.asarray(np.linalg.pinv(self.B), dtype=np.float64)
        self.lo, self.hi = units.lower, units.upper
        self.lsq = allocation == "lsq"
        self.units = units.units
        self.a = np.array([math.exp(-dt / t.time_constant) if t.time_constant > 0 else 0.0
                           for t in self.units])  # fmt: skip
        self.step_limit = np.array(
            [t.rate_limit * dt if t.rate_limit is not None else np.inf for t in self.units]
        )

    def step(self, k: int, u: Array) -> Array:
        """The wrench of step k from the command ``u`` (6) sent then (the thrusts and the
        demands of step k recorded)."""
        from sim_core.engines._allocation import lsq_mix, scale_mix

        prev = self.thrust[k - 1] if k > 0 else np.zeros(len(self.units))
        demand = self.demand[k]
        if self.lsq:
            last = self.demand[k - 1] if k > 0 else np.zeros(len(self.units))
            lsq_mix(u, self.B, self.pinv, self.lo, self.hi, last, demand)
        else:
            scale_mix(u, self.pinv, self.lo, self.hi, demand)
        out = np.empty_like(demand)
        for i, t in enumerate(self.units):
            d = float(demand[i])
            if t.curve is not None:
                c = np.clip(d / t.forward if d >= 0 else -d / t.reverse, -1.0, 1.0)
                out[i] = np.interp(c, [p[0] for p in t.curve], [p[1] for p in t.curve])
            else:
                out[i] = 0.0 if abs(d) <= t.dead_band else d
        f = self.a * prev + (1.0 - self.a) * out
        self.thrust[k] = prev + np.clip(f - prev, -self.step_limit, self.step_limit)
        return np.asarray(self.B @ self.thrust[k])


def _run_reference(
    scenario: Scenario,
    gains: Gains,
    vehicle: Vehicle,
    z: Array,
    stops: Sequence[int] = (),
    on_checkpoint: Checkpoint | None = None,
    estimator: Estimator | None = None,
) -> EngineRun:
    """The reference loop: SciPy's full Riccati solve at every step (or every
    ``scenario.solve_steps``, P held between).

    The controller (model ``vehicle``) is given the estimate stage's estimate (``estimator``,
    default: the measured state) from the measured state; the command it computes at
    step k reaches the thrusters at step k + d, saturated, and the thrusters' lag and rate
    limit give the applied tau; the plant (``scenario.plant_vehicle``) moves in the current.
    """
    controller = SDREController(vehicle, gains)
    plant = scenario.plant_vehicle(vehicle)
    meas = scenario.measurement_errors()
    delay = scenario.delay_steps
    lag = realism.lag_coefficients(scenario.dt, scenario.thruster_lag)
    rate = (
        np.array(scenario.thruster_rate_limit) if scenario.thruster_rate_limit is not None else None
    )
    current = np.array(scenario.current) if scenario.has_current else None
    dt = scenario.dt
    n = scenario.n_steps
    units = scenario.thrusters()
    thr = _ReferenceThrusters(units, scenario.allocation, dt, n) if units is not None else None
    t = np.arange(n + 1, dtype=np.float64) * dt
    x = np.empty((n + 1, 12))
    tau = np.empty((n + 1, 6))
    tau_cmd = np.empty((n + 1, 6))
    x[0] = scenario.initial_state()
    x_est = np.empty((n + 1, 12))
    stage = estimator or scenario.estimator_stage(vehicle)
    memory, settings = stage.initial_state(), stage.params_array()
    lead = scenario.lead_steps()
    ahead = scenario.ahead_steps
    share = scenario.feedforward
    hold = scenario.solve_steps
    P_held: Array | None = None  # with hold > 1: the last solve's P, until the next
    tau_ff = scenario.feedforward_trajectory(vehicle, z) if share > 0.0 else None
    extras = _plugin_stages(scenario)
    reason: str | None = None
    last = n
    stop_at = set(stops)
    stopped = False
    start = time.perf_counter()
    for k in range(n + 1):
        if k in stop_at and on_checkpoint is not None and not on_checkpoint(k, x[: k + 1], tau[:k]):
            stopped, last = True, k - 1
            break
        reason = _divergence(x[k], z[k], scenario.divergence_bound)
        if reason is None:
            try:
                known = scenario.disturbance_at(t[k]) if scenario.disturbance_known else None
                y = scenario.measured(x, k, meas)
                stage.step(k, dt, y, tau_cmd, memory, settings, x_est[k])
                # The estimate is predicted ``ahead`` steps (over the delay): so is the reference.
                j = min(k + ahead, n)
                ff = tau_ff[j] if tau_ff is not None else None
                if hold > 1 and k % hold == 0:
                    P_held = controller.riccati_at(x_est[k])
                tau_cmd[k] = controller.control(x_est[k], z[j], known, share, ff, P_held)
            except (RiccatiError, EulerSingularityError) as exc:
                reason = f"{type(exc).__name__}: {exc}"
        if reason is not None:
            last = k - 1
            break
        # The command path, written apart from ``engines._command.command_path`` on purpose:
        # this loop is the oracle the compiled one is checked against.
        if k >= delay:
            cmd = tau_cmd[k - delay]
            if k - delay >= 1 and lead.any():
                cmd = cmd + lead * (tau_cmd[k - delay] - tau_cmd[k - delay - 1])  # u + T du/dt
            sent = saturate(cmd, vehicle.tau_max) if scenario.saturation else cmd
        else:
            cmd = sent = np.zeros(6)  # the first command has not arrived yet
        if thr is not None:
            tau[k] = thr.step(k, cmd)
        elif scenario.has_actuator_dynamics:
            prev = tau[k - 1] if k > 0 else np.zeros(6)
            tau[k] = realism.apply_actuators(sent, prev, lag, rate, dt)
        else:
            tau[k] = sent
        if k < n:
            try:
                on_plant = _delivered(extras, k, dt, tau[k])
                x[k + 1] = rk4_step(plant, scenario, float(t[k]), x[k], on_plant, dt, current)
            except EulerSingularityError as exc:
                reason = f"{type(exc).__name__}: {exc}"
                last = k
                break
    elapsed = time.perf_counter() - start
    thrust, demand = (thr.thrust, thr.demand) if thr is not None else (None, None)
    return EngineRun(x, tau, tau_cmd, last, reason, elapsed, stopped, x_est=x_est,
                     thrust=thrust, thrust_cmd=demand)  # fmt: skip


def _check_engine(engine: str) -> None:
    if engine not in ENGINES:
        raise ModelInputError(f"unknown engine {engine!r} (known: {', '.join(ENGINES)})")


def simulate(
    scenario: Scenario,
    gains: Gains | None = None,
    *,
    vehicle: Vehicle | None = None,
    engine: str = "fast",
    checkpoints: Sequence[float] = (),
    on_checkpoint: Callable[[float, Array, Array], bool] | None = None,
    max_fallbacks: int | None = None,
    estimator: Estimator | None = None,
) -> SimulationResult:
    """Run one scenario in closed loop with the SDRE controller.

    Parameters
    ----------
    scenario : Scenario
    gains : Gains, optional
        Q/R diagonals; the scenario's paper gains when omitted.
    vehicle : Vehicle, optional
        Defaults to the scenario's parameter set.
    engine : {"fast", "reference"}
        The compiled warm-start engine, or SciPy's full solve at every step.
    checkpoints, on_checkpoint : optional
        At each time in ``checkpoints`` (s) the run calls ``on_checkpoint(t, x, tau)`` with
        the trajectory so far; a False answer stops it there (``stopped=True``; not a
        divergence). The tuner uses this to report intermediate values to Optuna's pruners.
    max_fallbacks : int, optional
        Fast engine only: end the run as diverged ("too stiff") once more steps than this
        needed a full Riccati solve. None (the default) never does, so both engines agree.
    estimator : Estimator, optional
        The estimate stage between the sensors and the controller
        (``sim_core.estimators``); by default the controller is given what they report.

    Returns
    -------
    SimulationResult
        Never raises for a numerical failure: a non-finite state, a Riccati failure, the
        Euler singularity or an error past the scenario's bound ends the run early with
        ``diverged=True`` and the reason.
    """
    _check_engine(engine)
    gains = gains if gains is not None else scenario.paper_gains
    vehicle = vehicle if vehicle is not None else Vehicle.load(scenario.vehicle)
    t = np.arange(scenario.n_steps + 1, dtype=np.float64) * scenario.dt
    z = scenario.reference_trajectory(t)
    stops = sorted({round(c / scenario.dt) for c in checkpoints if 0 < c <= scenario.duration})
    hook: Checkpoint | None = None
    if on_checkpoint is not None:
        callback = on_checkpoint

        def hook(k: int, x_so_far: Array, tau_so_far: Array) -> bool:
            return callback(float(t[k]), x_so_far, tau_so_far)

    if engine == "reference":
        run = _run_reference(scenario, gains, vehicle, z, stops, hook, estimator)
    else:
        from sim_core.engines.fast import run_fast  # numba only when the fast engine runs

        run = run_fast(
            scenario,
            gains,
            vehicle,
            z,
            estimator=estimator,
            checkpoints=stops,
            on_checkpoint=hook,
            max_fallbacks=max_fallbacks,
        )
    return _assemble(scenario, gains, vehicle, t, z, run, engine)


def _assemble(
    scenario: Scenario,
    gains: Gains,
    vehicle: Vehicle,
    t: Array,
    z: Array,
    run: EngineRun,
    engine: str,
) -> SimulationResult:
    """The result of ``run``: its valid steps (read-only views) and their metrics."""
    n = scenario.n_steps
    diverged = run.reason is not None
    last = run.last
    t_div = float(t[last + 1]) if diverged and last + 1 <= n else None
    keep = slice(0, max(last + 1, 0))
    # The command sent: the law's, with its lead when the command has one.
    sent = realism.led(run.tau_cmd[keep], scenario.lead_steps())
    x_est = run.x_est[keep] if run.x_est is not None else None
    thrusts = [a[keep] for a in (run.thrust, run.thrust_cmd) if a is not None]
    metrics = compute_metrics(
        t[keep],
        run.x[keep],
        z[keep],
        run.tau[keep],
        sent,
        dt=scenario.dt,
        window=scenario.steady_window,
        tau_max=vehicle.tau_max,
        size=vehicle.params.size,
        saturation=scenario.saturation,
        x_est=x_est,
        ahead=scenario.ahead_steps,
    )
    units = scenario.thrusters()
    if units is not None and thrusts:
        figures = thruster_metrics(
            thrusts[0], thrusts[1], units.lower, units.upper, units.names, sent,
            units.matrix, scenario.delay_steps,
        )  # fmt: skip
        metrics = dataclasses.replace(
            metrics,
            saturated_fraction=figures["saturated_fraction"],
            saturation_counts="thrusters",
            thrusters=figures,
        )
    # Views, not copies: a batch's candidates share one t and z, and no array is doubled.
    arrays = [a[keep] for a in (t, run.x, z, run.tau)] + [sent]
    for a in [*arrays, *([x_est] if x_est is not None else []), *thrusts]:
        a.flags.writeable = False
    return SimulationResult(
        scenario=scenario,
        gains=gains,
        t=arrays[0],
        x=arrays[1],
        z=arrays[2],
        tau=arrays[3],
        tau_cmd=arrays[4],
        metrics=metrics,
        diverged=diverged,
        reason=run.reason,
        t_diverged=t_div,
        elapsed_s=run.elapsed_s,
        engine=engine,
        engine_stats=run.stats,
        stopped=run.stopped,
        x_est=x_est,
        thrust=thrusts[0] if thrusts else None,
        thrust_cmd=thrusts[1] if thrusts else None,
    )


def evaluate_chunk(
    scenario: Scenario, gains: Sequence[Gains], engine: str = "fast"
) -> list[SimulationResult]:
    """Evaluate candidates one after another in this process (a batch's unit of work).

    The reference trajectory, the disturbance samples and the kernels' scratch arrays are
    made once and shared by all candidates of the chunk.
    """
    vehicle = Vehicle.load(scenario.vehicle)
    if engine == "reference":
        return [simulate(scenario, g, vehicle=vehicle, engine=engine) for g in gains]
    from sim_core.engines import _kernels
    from sim_core.engines.fast import disturbance_half_steps, run_fast

    t = np.arange(scenario.n_steps + 1, dtype=np.float64) * scenario.dt
    z = scenario.reference_trajectory(t)
    df = disturbance_half_steps(scenario)
    ws = _kernels.Workspace()
    runs = (run_fast(scenario, g, vehicle, z, df=df, workspace=ws) for g in gains)
    return [
        _assemble(scenario, g, vehicle, t, z, run, engine)
        for g, run in zip(gains, runs, strict=True)
    ]


def simulate_conditions(
    variants: Sequence[Scenario],
    gains: Gains,
    *,
    vehicle: Vehicle | None = None,
    engine: str = "fast",
    max_fallbacks: int | None = None,
    checkpoints: Sequence[float] = (),
    on_checkpoint: Callable[[float, list[SimulationResult]], bool] | None = None,
    halt_on_failure: bool = False,
    estimator: Estimator | None = None,
) -> list[SimulationResult]:
    """One candidate under several conditions of one scenario; results in their order.

    ``variants`` are the scenario with each condition's overrides (plant, noise draw,
    current: ``tuner.conditions``). The fast engine runs them in lockstep groups
    (``sim_core.engines._lanes``: one Schur form and vectorized Lyapunov solves shared by
    the group), the reference engine one after another. Each result is the run
    :func:`simulate` gives that variant, to the Riccati tolerance.

    At each time in ``checkpoints`` (s) a group pauses and calls ``on_checkpoint(t,
    results)`` with its conditions' results so far (a running condition's trajectory up to
    the step before t; a diverged one's as it ended); a False answer stops the group there
    (its running conditions' results get ``stopped=True``) and the groups after it are not
    run (their results are absent: the list is shorter). The reference engine runs each
    condition to its end and then replays the same pauses, so both engines give the
    callback the same views.

    ``halt_on_failure`` (fast engine): a group stops as soon as one of its conditions
    diverges (the others get ``stopped=True``) and the groups after it are not run, for a
    caller to whom one failure decides (a robust trial). The reference engine runs them all.
    """
    _check_engine(engine)
    if not variants:
        return []
    first = variants[0]
    vehicle = vehicle if vehicle is not None else Vehicle.load(first.vehicle)
    t = np.arange(first.n_steps + 1, dtype=np.float64) * first.dt
    z = first.reference_trajectory(t)
    stops = sorted({round(c / first.dt) for c in checkpoints if 0 < c <= first.duration})
    go_on = True

    def assemble(group: Sequence[Scenario], runs: Sequence[EngineRun]) -> list[SimulationResult]:
        return [
            _assemble(v, gains, vehicle, t, z, r, engine) for v, r in zip(group, runs, strict=True)
        ]

    def hook(group: Sequence[Scenario]) -> Callable[[int, list[EngineRun]], bool]:
        def call(k: int, runs: list[EngineRun]) -> bool:
            nonlocal go_on
            assert on_checkpoint is not None
            go_on = on_checkpoint(float(t[k]), assemble(group, runs))
            return go_on

        return call

    if engine == "reference":
        out: list[SimulationResult] = []
        for v in variants:
            run = _run_reference(v, gains, vehicle, z, estimator=estimator)
            out.append(_assemble(v, gains, vehicle, t, z, run, engine))
        if on_checkpoint is None or not stops:
            return out
        return _replay_pauses(out, stops, on_checkpoint, t, vehicle)
    from sim_core.engines._lanes import group_ranges
    from sim_core.engines.fast import run_fast_lanes

    results: list[SimulationResult] = []
    for g0, g1 in group_ranges(len(variants)):
        group = variants[g0:g1]
        runs = run_fast_lanes(
            group,
            gains,
            vehicle,
            z,
            estimator=estimator,
            max_fallbacks=max_fallbacks,
            checkpoints=stops,
            on_checkpoint=hook(group) if on_checkpoint is not None else None,
            halt_on_failure=halt_on_failure,
        )
        results += assemble(group, runs)
        if not go_on or (halt_on_failure and any(r.diverged for r in results[g0:])):
            break
    return results


def truncated(
    result: SimulationResult, k: int, vehicle: Vehicle, *, stopped: bool = False
) -> SimulationResult:
    """``result``'s first ``k`` steps (0 .. k - 1) with their metrics: the run as a pause at
    step k shows it (a tuner's pruning reference: the paper's gains at a checkpoint)."""
    sc = result.scenario
    t = np.arange(sc.n_steps + 1, dtype=np.float64) * sc.dt
    z = np.asarray(result.z)
    run = EngineRun(
        x=np.asarray(result.x),
        tau=np.asarray(result.tau),
        tau_cmd=np.asarray(result.tau_cmd),
        last=min(k - 1, result.t.shape[0] - 1),
        reason=None,
        elapsed_s=0.0,
        stopped=stopped,
    )
    return _assemble(sc, result.gains, vehicle, t, z, run, result.engine)


def _replay_pauses(
    results: list[SimulationResult],
    stops: Sequence[int],
    on_checkpoint: Callable[[float, list[SimulationResult]], bool],
    t: Array,
    vehicle: Vehicle,
) -> list[SimulationResult]:
    """``simulate_conditions``' pauses after the reference engine's full runs: the same
    groups, the same partial views at each pause, the same stop."""
    from sim_core.engines._lanes import group_ranges

    def at(i: int, k: int, stopped: bool) -> SimulationResult:
        r = results[i]
        if r.diverged and r.t.shape[0] < k:
            return r  # it had ended before this pause
        return truncated(r, k, vehicle, stopped=stopped)

    out: list[SimulationResult] = []
    for g0, g1 in group_ranges(len(results)):
        idx = range(g0, g1)
        for k in stops:
            if not on_checkpoint(float(t[k]), [at(i, k, False) for i in idx]):
                return out + [at(i, k, True) for i in idx]
        out += [results[i] for i in idx]
    return out


def simulate_batch(
    scenario: Scenario,
    candidates: Sequence[Gains],
    *,
    engine: str = "fast",
    processes: int = 1,
    executor: Executor | None = None,
) -> list[SimulationResult]:
    """Evaluate N gain candidates on one scenario; results in the candidates' order.

    What it is for: the batched evaluation path of ``sim_core``, for callers that have many
    runs of one scenario at once and want what does not depend on the gains (reference,
    disturbance samples, scratch arrays) made once. Today the engine benchmark's throughput
    figure uses it; it is the entry point for robust tuning's evaluation of one candidate
    over many conditions, and for a population's worth of candidates. The tuner's single
    trials call :func:`simulate`.

    Parameters
    ----------
    processes : int
        1 runs in this process; more split the candidates into that many contiguous chunks,
        one per worker process (one core each).
    executor : concurrent.futures.Executor, optional
        A pool to run the chunks on, kept warm by the caller (worker start-up, imports and
        loading the compiled kernels cost about a second per process). Without one, a pool
        of spawned processes is made for this call.
    """
    _check_engine(engine)
    if processes < 1:
        raise ModelInputError(f"processes must be at least 1, got {processes}")
    cands = list(candidates)
    if processes == 1 or len(cands) <= 1:
        return evaluate_chunk(scenario, cands, engine)
    workers = min(processes, len(cands))
    bounds = np.linspace(0, len(cands), workers + 1).round().astype(int)
    chunks = [cands[a:b] for a, b in itertools.pairwise(bounds)]
    args = ([scenario] * workers, chunks, [engine] * workers)
    if executor is not None:
        parts = list(executor.map(evaluate_chunk, *args))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            parts = list(pool.map(evaluate_chunk, *args))
    return [r for part in parts for r in part]
