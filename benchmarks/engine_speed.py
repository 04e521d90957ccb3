"""Reference engine against fast engine: speed, agreement and memory, on one core.

Runs the 60 s ``spiral`` and ``station-dist`` scenarios with the paper's gains, side by side
in one process with BLAS and OpenMP threads set to 1, and prints a table (``--json``: one
JSON object). Figures are medians over ``--repeats`` runs.

    python benchmarks/engine_speed.py            # table
    python benchmarks/engine_speed.py --json     # machine-readable
    python benchmarks/engine_speed.py --quick    # 1 repeat, batch of 8 (smoke test)

What it measures:

- ``reference_s_per_run`` / ``fast_s_per_run``: wall time of one 60 s run (the engines'
  own loop time, start-up and compilation excluded; the first fast run is a warm-up);
- ``speedup``: reference over fast, single run;
- ``batch_speedup``: reference time per run over the fast engine's time per run in a batch
  of 64 on one core (``simulate_batch``, whole call timed);
- ``batch_runs_per_s``: runs per second of that batch on 1 process and on 2 processes
  (a pool started and warmed before timing; its start-up is reported separately);
- ``max_state_diff``: largest |x_fast - x_reference| over both trajectories, m and rad;
- ``peak_rss_mb``: peak resident memory of a fresh process that runs the batch of 64;
- ``levers``: microseconds per step with each speed-up switched on in turn;
- ``realism_cost_ratio``: the fast engine's time on the 60 s ``spiral-path`` with every
  effect of the realistic loop on (typical sensors, 20 ms delay, 0.1 s thruster lag, a rate
  limit, a perturbed plant, a current) over the same run with all of them off; ``realism``
  holds each effect alone, the iterations per step, and the engines' agreement (20 s);
- ``nav_cost_ratio``: the same with the controller a real vehicle runs (multi-rate
  sensors instead of raw noise, the EKF, the lead command) over the ideal run;
  ``nav_feedforward_cost_ratio`` with the model's feedforward on as well;
  ``nav_solve_period_cost_ratio`` with the controller's Riccati equation solved every
  ``NAV_SOLVE_PERIOD`` (50 Hz; P held between solves, the gains re-formed every step);
  ``realism.cost_floor.warm_start_residual`` why it stays above the ideal run's: how far
  each step's warm start is from its solution along the ideal loop, the nav loop's true
  state and the estimate its controller is given;
- ``conditions_cost_ratio``: the time of one robust trial (the paper's gains on K = 16
  conditions of ``spiral-path-real``, no pruning) over one nominal run of that scenario.
"""

from __future__ import annotations

import os

# One core for BLAS/OpenMP, before numpy is imported anywhere.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from multiprocessing import get_context  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from sim_core import Gains, Vehicle, get_scenario, simulate  # noqa: E402
from sim_core.engines.fast import Solver, run_fast  # noqa: E402
from sim_core.realism import SENSOR_PRESETS  # noqa: E402
from sim_core.simulate import evaluate_chunk, simulate_batch  # noqa: E402

SCENARIOS = ("spiral", "station-dist")
ROOT = Path(__file__).resolve().parents[1]


def _candidates(name: str, n: int, seed: int = 0) -> list[Gains]:
    """The paper's gains and n - 1 log-uniform variations within a factor 10."""
    base = get_scenario(name).paper_gains
    rng = np.random.default_rng(seed)
    out = [base]
    for _ in range(n - 1):
        f = np.exp(rng.uniform(-np.log(10), np.log(10), 18))
        out.append(Gains(tuple(np.array(base.q) * f[:12]), tuple(np.array(base.r) * f[12:])))
    return out


def _rss_child(name: str, batch: int) -> dict[str, float]:
    """Run the batch in a fresh interpreter and read its peak RSS.

    VmHWM, not getrusage: Linux carries ru_maxrss across fork and exec, so a child of this
    (large) process would report this process's peak instead of its own.
    """
    code = (
        "import os, json, resource, time\n"
        "for v in ('OPENBLAS_NUM_THREADS','OMP_NUM_THREADS','MKL_NUM_THREADS'):"
        " os.environ[v] = '1'\n"
        "import sys; sys.path.insert(0, os.getcwd())\n"
        "from benchmarks.engine_speed import _candidates\n"
        "from sim_core import get_scenario\n"
        "from sim_core.simulate import simulate_batch\n"
        f"sc = get_scenario({name!r}); c = _candidates({name!r}, {batch})\n"
        "t = time.perf_counter(); r = simulate_batch(sc, c); t = time.perf_counter() - t\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
        "print(json.dumps({'rss_mb': int(hwm.split()[1]) / 1024, 'seconds': t, 'runs': len(r)}))\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _levers(name: str) -> dict[str, float]:
    """Microseconds per step of the fast engine with its refinements switched on in turn."""
    sc = get_scenario(name)
    v = Vehicle.load(sc.vehicle)
    z = sc.reference_trajectory(np.arange(sc.n_steps + 1, dtype=np.float64) * sc.dt)
    variants = {
        "compiled model, SciPy full solve every step": {"max_iter": 0},
        "+ Newton-Kleinman warm start (dgees + sylvester_tt)": {
            "chord": False,
            "extrapolate": False,
        },
        "+ extrapolated start": {"chord": False},
        "+ chord (reused Schur form) = default": {},
    }
    out = {}
    for label, kw in variants.items():
        times = []
        for _ in range(3):
            r = run_fast(sc, sc.paper_gains, v, z, solver=Solver(**kw))  # type: ignore[arg-type]
            times.append(r.elapsed_s)
        out[label] = 1e6 * statistics.median(times) / sc.n_steps
    return out


#: The realistic loop at its fullest: every effect of ``sim_core.realism`` at once.
ALL_EFFECTS: dict[str, Any] = {
    "sensor_noise": SENSOR_PRESETS["raw"],
    "noise_seed": 1,
    "delay": 0.02,
    "thruster_lag": 0.1,
    "thruster_rate_limit": 2000.0,
    "perturb": {"X_udot": 1.2, "Y_vdot": 0.8, "Y_v": 0.7, "Z_ww": 1.3, "buoyancy": 1.01},
    "current": (0.2, -0.1, 0.05),
}
#: The controller a real vehicle runs, on top of every other effect: the multi-rate suite
#: instead of raw noise, the EKF, the lead command (``sim_core.sensors``, ``navigation``).
NAV_EFFECTS: dict[str, Any] = {
    **{k: v for k, v in ALL_EFFECTS.items() if k != "sensor_noise"},
    "sensor_suite": "typical",
    "estimator": "ekf",
    "command": "lead",
}
#: The solve period a vehicle's computer would budget (``solve_period``): 50 Hz against the
#: 100 Hz control step; ``benchmarks/solve_period.py`` measures what periods cost in tracking.
NAV_SOLVE_PERIOD = 0.02
#: Each effect alone (the keys of ALL_EFFECTS it sets).
EFFECTS = {
    "sensors": ("sensor_noise", "noise_seed"),
    "delay": ("delay",),
    "thruster lag and rate limit": ("thruster_lag", "thruster_rate_limit"),
    "model mismatch": ("perturb",),
    "current": ("current",),
}


def _realism(repeats: int) -> dict[str, Any]:
    """Fast-engine time of the realistic loop against the ideal one, on spiral-path."""
    off = get_scenario("spiral-path")

    def timed(sc: Any) -> tuple[float, dict[str, int] | None]:
        runs = [simulate(sc) for _ in range(repeats)]
        return statistics.median(r.elapsed_s for r in runs), runs[0].engine_stats

    t_off, stats_off = timed(off)
    per: dict[str, Any] = {}
    for label, keys in EFFECTS.items():
        t, stats = timed(off.with_overrides(**{k: ALL_EFFECTS[k] for k in keys}))
        per[label] = {
            "ratio": t / t_off,
            "iterations_per_step": (stats or {}).get("iterations", 0) / off.n_steps,
        }
    t_on, stats_on = timed(off.with_overrides(**ALL_EFFECTS))
    t_nav, stats_nav = timed(off.with_overrides(**NAV_EFFECTS))
    t_ff, stats_ff = timed(off.with_overrides(**NAV_EFFECTS, feedforward=1.0))
    t_sp, stats_sp = timed(off.with_overrides(**NAV_EFFECTS, solve_period=NAV_SOLVE_PERIOD))
    # The same loop given the true state: what the estimate's roughness costs.
    no_sensing = ("sensor_suite", "estimator", "command")
    true_state = off.with_overrides(**{k: v for k, v in NAV_EFFECTS.items() if k not in no_sensing})
    _, stats_true = timed(true_state)
    short = off.with_overrides(duration=20.0, **ALL_EFFECTS)
    agree = float(np.max(np.abs(simulate(short).x - simulate(short, engine="reference").x)))
    short_nav = off.with_overrides(duration=20.0, **NAV_EFFECTS)
    agree_nav = float(
        np.max(np.abs(simulate(short_nav).x - simulate(short_nav, engine="reference").x))
    )
    # Why the ratio stays above 1.3 with noise on: each extra iteration is one Lyapunov
    # solve and one residual, and the 1.3 budget per step is smaller than one of them.
    costs = _kernel_costs()
    warm = _warm_start_residuals()
    steps = off.n_steps
    it_off = (stats_off or {}).get("iterations", 0) / steps
    it_on = (stats_on or {}).get("iterations", 0) / steps
    per_iter = costs["lyapunov_solve_us"] + costs["residual_us"]
    floor = {
        **costs,
        "ideal_us_per_step": 1e6 * t_off / steps,
        "all_effects_us_per_step": 1e6 * t_on / steps,
        "extra_iterations_per_step": it_on - it_off,
        "extra_us_per_extra_iteration": 1e6 * (t_on - t_off) / steps / max(it_on - it_off, 1e-9),
        "budget_us_per_step_at_1_3": 0.3e6 * t_off / steps,
        "one_correction_us": per_iter,
        "warm_start_residual": warm,
        "ratio_if_only_extra_iterations_cost": 1.0
        + (it_on - it_off) * per_iter / (1e6 * t_off / steps),
    }
    return {
        "realism_cost_ratio": t_on / t_off,
        "nav_cost_ratio": t_nav / t_off,
        "nav_s_per_run": t_nav,
        "nav_feedforward_cost_ratio": t_ff / t_off,
        "nav_feedforward_iterations_per_step": (stats_ff or {}).get("iterations", 0) / off.n_steps,
        "nav_iterations_per_step": (stats_nav or {}).get("iterations", 0) / off.n_steps,
        "nav_solve_period_s": NAV_SOLVE_PERIOD,
        "nav_solve_period_cost_ratio": t_sp / t_off,
        "nav_solve_period_iterations_per_step": (stats_sp or {}).get("iterations", 0) / off.n_steps,
        "nav_true_state_iterations_per_step": (stats_true or {}).get("iterations", 0) / off.n_steps,
        "max_state_diff_nav_20s": agree_nav,
        "cost_floor": floor,
        "ideal_s_per_run": t_off,
        "all_effects_s_per_run": t_on,
        "iterations_per_step": {
            "ideal": (stats_off or {}).get("iterations", 0) / off.n_steps,
            "all effects": (stats_on or {}).get("iterations", 0) / off.n_steps,
        },
        "each_effect": per,
        "max_state_diff_all_effects_20s": agree,
    }


def _warm_start_residuals(window: tuple[int, int] = (1000, 1100)) -> dict[str, float]:
    """Median relative CARE residual of the warm start the kernel would take (the best of the
    last solution and its linear and quadratic extrapolations), with exact solutions (SciPy)
    at every step of ``window``, along three trajectories of ``spiral-path`` with the
    paper's gains: the ideal loop's state, the nav loop's true state and its estimate (what
    the controller is given). Each chord iteration gains about a decade and a half of it
    towards the solver's tolerance (measured: 3.72 iterations a step from 5e-5, 1.07 from
    6.5e-10): the reason the nav loop's iterations per step do not come back to the ideal
    loop's."""
    from sim_core.riccati import care_residual, solve_care

    off = get_scenario("spiral-path", duration=12.0)
    nav = off.with_overrides(**NAV_EFFECTS)
    ideal, run = simulate(off), simulate(nav)
    veh = Vehicle.load(off.vehicle)
    q, r = off.paper_gains.Q, off.paper_gains.R

    def median_start(states: Any) -> float:
        hist: list[Any] = []
        best: list[float] = []
        for k in range(*window):
            A, B = veh.sdc(states[k])
            if len(hist) >= 3:
                p1, p2, p3 = hist[-1], hist[-2], hist[-3]
                starts = (p1, 2.0 * p1 - p2, 3.0 * (p1 - p2) + p3)
                best.append(min(care_residual(A, B, q, r, p) for p in starts))
            hist.append(solve_care(A, B, q, r))
        return float(np.median(best))

    assert run.x_est is not None
    return {
        "ideal": median_start(ideal.x),
        "nav_true_state": median_start(run.x),
        "nav_estimate": median_start(run.x_est),
        "tolerance": Solver().tol,
    }


def _kernel_costs(reps: int = 20000) -> dict[str, float]:
    """Microseconds of one Schur factorization, Lyapunov solve and CARE residual at n = 12.

    Timed in compiled loops (no Python call per solve) on the paper's closed loop at a
    moving state of spiral-path: the cost floor of one Riccati correction, which tells how
    far the realistic loop's extra iterations per step can be made cheap.
    """
    from numba import njit

    from sim_core.engines import _kernels as kern
    from sim_core.riccati import solve_care

    sc = get_scenario("spiral-path")
    x = sc.initial_state()
    x[1], x[3], x[11] = 0.2, 0.1, 0.05  # surge, sway and yaw rates: a closed loop in motion
    A, B = Vehicle.load(sc.vehicle).sdc(x)
    g = sc.paper_gains
    P = solve_care(A, B, g.Q, g.R)
    E = B @ np.linalg.inv(g.R) @ B.T
    acl = np.ascontiguousarray(A - E @ P)
    ws = kern.Workspace()
    _, cols, vecs, _, _, work, ints, chars, _ = ws.arrays()
    aeta = np.ascontiguousarray(A[1::2, 1::2])
    gg = np.ascontiguousarray(E[1::2, 1::2])
    qd = np.array(g.q)
    w = np.ascontiguousarray(1e-3 * P)
    scratch = np.zeros((3, 12, 12))

    # Arrays go in as arguments: a closure's arrays would be frozen read-only constants.
    @njit
    def schur_loop(n: int, a: Any, c: Any, v: Any, wk: Any, it: Any, ch: Any) -> float:
        s = 0.0
        for _ in range(n):
            s += kern.schur(a, c[0], c[1], v[0], v[1], wk, it, ch)
        return s

    @njit
    def lyap_loop(n: int, c: Any, rhs: Any, x: Any) -> None:
        for _ in range(n):
            kern.lyap_solve(c[0], c[1], rhs, x[0], c[2], c[3])

    @njit
    def residual_loop(n: int, p: Any, ae: Any, ge: Any, q: Any, x: Any) -> float:
        s = 0.0
        for _ in range(n):
            s += kern.residual(p, ae, ge, q, x[0], x[1], x[2])
        return s

    calls: list[tuple[str, Any, tuple[Any, ...]]] = [
        ("schur_us", schur_loop, (acl, cols, vecs, work, ints, chars)),
        ("lyapunov_solve_us", lyap_loop, (cols, w, scratch)),
        ("residual_us", residual_loop, (P, aeta, gg, qd, scratch)),
    ]
    out: dict[str, float] = {}
    for label, fn, args in calls:
        fn(10, *args)  # compile; after the Schur loop, cols hold the closed loop's form
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            fn(reps, *args)
            best = min(best, (time.perf_counter() - t0) / reps)
        out[label] = 1e6 * best
    return out


def _conditions_cost(repeats: int) -> dict[str, Any]:
    """One K = 16 robust trial against one nominal run, on spiral-path-real.

    Measured in pairs, a nominal run and a trial back to back, and reported as the median of
    the pairs' ratios: this machine's speed drifts by 10-20 % from minute to minute, which
    medians of separate series turned into ratios from 7.5 to 9.3 of the same code.
    """
    from tuner.conditions import ConditionsSpec, draw
    from tuner.objective import ObjectiveSpec, SdreObjective

    sc = get_scenario("spiral-path-real")
    conds = draw(ConditionsSpec(k=16), seed=0)
    obj = SdreObjective([sc], ObjectiveSpec(), conditions=conds)
    obj.evaluate(sc.paper_gains)  # compile or load the lanes' kernel
    nominal: list[float] = []
    trials: list[float] = []
    for _ in range(max(3, repeats)):
        nominal.append(simulate(sc).elapsed_s)
        t0 = time.perf_counter()
        ev = obj.evaluate(sc.paper_gains)
        trials.append(time.perf_counter() - t0)
    ratios = sorted(t / n for t, n in zip(trials, nominal, strict=True))
    res = ev.results[sc.name]
    return {
        "conditions_cost_ratio": statistics.median(ratios),
        "ratio_min_max": [ratios[0], ratios[-1]],
        "pairs": len(ratios),
        "k": 16,
        "lanes": (res.engine_stats or {}).get("group_lanes"),
        "trial_s": statistics.median(trials),
        "nominal_run_s": statistics.median(nominal),
    }


def _allocation_cost(repeats: int) -> dict[str, Any]:
    """Fast-engine time of a 60 s run of the BlueROV2 survey flying the Heavy's eight
    thrusters (``allocation`` scale and lsq) against the same run on the box of the same
    file (its per-axis capacity, the same 0.1 s lag per axis), and the share of steps with a
    thruster at its limit (how often lsq leaves its unconstrained fast path)."""
    import dataclasses

    from sim_core.mission import load_mission

    base = dataclasses.replace(
        load_mission(str(ROOT / "examples" / "bluerov2-survey.yaml")), duration=60.0
    )
    flights = {
        "box": dataclasses.replace(base, allocation="box", thruster_lag=(0.1,) * 6),
        "scale": dataclasses.replace(base, allocation="scale"),
        "lsq": dataclasses.replace(base, allocation="lsq"),
    }
    out: dict[str, Any] = {}
    first = {label: simulate(sc) for label, sc in flights.items()}  # compile or load the cache
    # Rounds of the three, interleaved: the machine's speed drifts between minutes (measured:
    # the box's run 0.243 s in one run of this row, 0.369 s in the next), which one loop
    # timed after another would read as the allocation's cost.
    times: dict[str, list[float]] = {label: [] for label in flights}
    for _ in range(repeats):
        for label, sc in flights.items():
            times[label].append(simulate(sc).elapsed_s)
    for label, run in first.items():
        out[label] = {
            "s_per_run": statistics.median(times[label]),
            "saturated_fraction": run.metrics.saturated_fraction,
            "saturation_counts": run.metrics.saturation_counts,
        }
    for label in ("scale", "lsq"):
        out[f"{label}_cost_ratio"] = out[label]["s_per_run"] / out["box"]["s_per_run"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=3, help="runs per engine and scenario")
    ap.add_argument("--batch", type=int, default=64, help="candidates in the batch")
    ap.add_argument("--quick", action="store_true", help="1 repeat, batch of 8")
    args = ap.parse_args()
    if args.quick:
        args.repeats, args.batch = 1, 8

    def log(*a: object) -> None:
        """Progress on stderr, unless the output is JSON (then quiet)."""
        if not args.json:
            print(*a, file=sys.stderr)

    simulate(get_scenario("spiral", duration=0.1), engine="fast")  # compile or load the cache
    per: dict[str, dict[str, Any]] = {}
    for name in SCENARIOS:
        sc = get_scenario(name)
        log(f"{name}: reference x{args.repeats} ...")
        ref = [simulate(sc, engine="reference") for _ in range(args.repeats)]
        log(f"{name}: fast x{max(args.repeats, 5)} ...")
        fast = [simulate(sc, engine="fast") for _ in range(max(args.repeats, 5))]
        diff = float(np.max(np.abs(fast[0].x - ref[0].x)))
        log(f"{name}: batch of {args.batch} on 1 process ...")
        cands = _candidates(name, args.batch)
        t0 = time.perf_counter()
        simulate_batch(sc, cands)
        t_batch1 = time.perf_counter() - t0
        log(f"{name}: batch of {args.batch} on 2 processes ...")
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as pool:
            list(
                pool.map(
                    evaluate_chunk, [get_scenario(name, duration=0.1)] * 2, [cands[:1], cands[:1]]
                )
            )
            t_start = time.perf_counter() - t0
            t0 = time.perf_counter()
            simulate_batch(sc, cands, processes=2, executor=pool)
            t_batch2 = time.perf_counter() - t0
        per[name] = {
            "reference_s_per_run": statistics.median(r.elapsed_s for r in ref),
            "fast_s_per_run": statistics.median(r.elapsed_s for r in fast),
            "batch_s_per_run_1proc": t_batch1 / args.batch,
            "batch_runs_per_s": {"1": args.batch / t_batch1, "2": args.batch / t_batch2},
            "pool_start_s_2proc": t_start,
            "max_state_diff": diff,
            "max_error_diff": max(
                abs(fast[0].metrics.max_error[a] - ref[0].metrics.max_error[a])
                for a in ref[0].metrics.max_error
            ),
            "fast_stats": fast[0].engine_stats,
        }
        log(f"{name}: levers ...")
        per[name]["levers_us_per_step"] = _levers(name)
        per[name]["reference_us_per_step"] = 1e6 * per[name]["reference_s_per_run"] / sc.n_steps
    log("realistic loop on spiral-path ...")
    realism = _realism(max(args.repeats, 5))
    log("a robust trial (K = 16) ...")
    robust = _conditions_cost(max(args.repeats, 3))
    log("thrust allocation on the BlueROV2 survey (60 s) ...")
    allocation = _allocation_cost(max(args.repeats, 5))
    log("peak memory of a fresh process running the batch ...")
    rss = _rss_child("spiral", args.batch)

    def mean(key: str) -> float:
        return float(np.mean([per[n][key] for n in SCENARIOS]))

    ref_s, fast_s, batch_s = (
        mean("reference_s_per_run"),
        mean("fast_s_per_run"),
        mean("batch_s_per_run_1proc"),
    )
    report = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "repeats": args.repeats,
        "batch": args.batch,
        "reference_s_per_run": ref_s,
        "fast_s_per_run": fast_s,
        "speedup": ref_s / fast_s,
        "batch_speedup": ref_s / batch_s,
        "batch_runs_per_s": {
            "1": float(np.mean([per[n]["batch_runs_per_s"]["1"] for n in SCENARIOS])),
            "2": float(np.mean([per[n]["batch_runs_per_s"]["2"] for n in SCENARIOS])),
        },
        "max_state_diff": max(per[n]["max_state_diff"] for n in SCENARIOS),
        "peak_rss_mb": rss["rss_mb"],
        "benchmark_process_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "realism_cost_ratio": realism["realism_cost_ratio"],
        "nav_cost_ratio": realism["nav_cost_ratio"],
        "nav_feedforward_cost_ratio": realism["nav_feedforward_cost_ratio"],
        "nav_solve_period_cost_ratio": realism["nav_solve_period_cost_ratio"],
        "realism": realism,
        "conditions_cost_ratio": robust["conditions_cost_ratio"],
        "conditions": robust,
        "allocation": allocation,
        "scenarios": per,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{'':34}{'spiral':>14}{'station-dist':>14}")
    rows = [
        ("reference s/run", "reference_s_per_run", "{:.3f}"),
        ("fast s/run", "fast_s_per_run", "{:.4f}"),
        ("fast s/run in a batch (1 proc)", "batch_s_per_run_1proc", "{:.4f}"),
        ("max |x_fast - x_ref|", "max_state_diff", "{:.2e}"),
    ]
    for label, key, fmt in rows:
        print(f"{label:34}" + "".join(f"{fmt.format(per[n][key]):>14}" for n in SCENARIOS))
    for procs in ("1", "2"):
        print(
            f"{'batch runs/s on ' + procs + ' proc':34}"
            + "".join(f"{per[n]['batch_runs_per_s'][procs]:>14.1f}" for n in SCENARIOS)
        )
    print(
        f"{'fast-engine fall-backs':34}"
        + "".join(f"{per[n]['fast_stats']['fallbacks']:>14d}" for n in SCENARIOS)
    )
    print()
    print(f"{'us per step':50}{'spiral':>12}{'station-dist':>14}")
    print(
        f"{'reference (numpy model, SciPy CARE every step)':50}"
        + "".join(f"{per[n]['reference_us_per_step']:>12.1f}" for n in SCENARIOS)
    )
    for label in per[SCENARIOS[0]]["levers_us_per_step"]:
        print(
            f"{label:50}"
            + "".join(f"{per[n]['levers_us_per_step'][label]:>12.1f}" for n in SCENARIOS)
        )
    print()
    print(
        f"realistic loop (spiral-path, fast engine): {realism['ideal_s_per_run']:.3f} s ideal, "
        f"{realism['all_effects_s_per_run']:.3f} s with every effect: realism_cost_ratio "
        f"{realism['realism_cost_ratio']:.2f}; engines agree to "
        f"{realism['max_state_diff_all_effects_20s']:.1e}"
    )
    for label, e in realism["each_effect"].items():
        print(f"  {label:30} x{e['ratio']:.2f}  ({e['iterations_per_step']:.2f} iterations/step)")
    print(
        f"  the controller a real vehicle runs (typical multi-rate sensors, EKF, lead, and the "
        f"rest): {realism['nav_s_per_run']:.3f} s, nav_cost_ratio {realism['nav_cost_ratio']:.2f} "
        f"({realism['nav_iterations_per_step']:.2f} iterations/step); engines agree to "
        f"{realism['max_state_diff_nav_20s']:.1e}"
    )
    print(
        f"  the same with the model's feedforward (feedforward 1): nav_feedforward_cost_ratio "
        f"{realism['nav_feedforward_cost_ratio']:.2f} "
        f"({realism['nav_feedforward_iterations_per_step']:.2f} iterations/step)"
    )
    print(
        f"  the same with the Riccati equation solved every {NAV_SOLVE_PERIOD:g} s (P held "
        f"between): nav_solve_period_cost_ratio {realism['nav_solve_period_cost_ratio']:.2f} "
        f"({realism['nav_solve_period_iterations_per_step']:.2f} iterations/step)"
    )
    fl = realism["cost_floor"]
    print(
        f"  per step: ideal {fl['ideal_us_per_step']:.1f} us, every effect "
        f"{fl['all_effects_us_per_step']:.1f} us ({fl['extra_iterations_per_step']:.2f} more "
        f"iterations, {fl['extra_us_per_extra_iteration']:.1f} us each); x1.3 leaves "
        f"{fl['budget_us_per_step_at_1_3']:.1f} us per step, one correction costs "
        f"{fl['one_correction_us']:.1f} us (Lyapunov {fl['lyapunov_solve_us']:.1f}, residual "
        f"{fl['residual_us']:.1f}), a Schur form {fl['schur_us']:.1f} us"
    )
    ws = fl["warm_start_residual"]
    print(
        f"  warm start's relative residual (median; tolerance {ws['tolerance']:.0e}): ideal "
        f"loop {ws['ideal']:.1e}, nav loop's true state {ws['nav_true_state']:.1e}, its "
        f"estimate {ws['nav_estimate']:.1e}; the nav loop given the true state: "
        f"{realism['nav_true_state_iterations_per_step']:.2f} iterations/step"
    )
    print(
        f"robust trial, K = 16 on spiral-path-real ({robust['lanes']} lanes): "
        f"{robust['trial_s']:.2f} s against {robust['nominal_run_s']:.3f} s per nominal run: "
        f"conditions_cost_ratio {robust['conditions_cost_ratio']:.1f} (median of "
        f"{robust['pairs']} pairs, {robust['ratio_min_max'][0]:.1f} to "
        f"{robust['ratio_min_max'][1]:.1f})"
    )
    al = allocation
    print(
        f"thrust allocation (BlueROV2 survey, 60 s, 8 thrusters): box {al['box']['s_per_run']:.3f}"
        f" s, scale x{al['scale_cost_ratio']:.2f}, lsq x{al['lsq_cost_ratio']:.2f} (a thruster "
        f"at its limit on {al['scale']['saturated_fraction']:.0%} and "
        f"{al['lsq']['saturated_fraction']:.0%} of steps)"
    )
    print()
    print(
        f"speedup {report['speedup']:.1f}x, batch_speedup {report['batch_speedup']:.1f}x, "
        f"max_state_diff {report['max_state_diff']:.2e}, "
        f"peak RSS of a batch of {args.batch}: {report['peak_rss_mb']:.0f} MB"
    )


if __name__ == "__main__":
    main()
