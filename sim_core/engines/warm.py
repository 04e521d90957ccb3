"""Compile the fast engine's kernels into numba's disk cache now, once, for every process after.

    python -m sim_core.engines.warm          # prints what it flew and how long it took

numba compiles a kernel the first time a process calls it, and caches the result on disk
(``engines/_cache.py``); processes that start before the cache holds a kernel each compile it
themselves. A test run starts many processes at once (the test workers, the servers' workers,
the command line under test), so on a fresh machine they compiled the same kernels side by
side. ``./test.sh`` runs this first, so the compilation happens once; an image or a machine
that will run many workers can run it once at set-up for the same reason.

What it flies are short runs of each loop the kernels are specialized for: the ideal loop,
the realistic loop (noise, delay, lag, rate limit, a perturbed plant, a current), the
navigation loops (multi-rate sensors with the hold and with the EKF, the lead, the
feedforward, the solve at its own period), and the lockstep lanes of robust trials.
"""

from __future__ import annotations

import time

import numpy as np

#: The scenarios flown, with the settings that select each compiled variant.
RUNS: tuple[tuple[str, dict[str, object]], ...] = (
    ("station", {}),
    ("spiral-path-real", {}),
    ("spiral-path-nav", {}),
    ("spiral-path-nav", {"estimator": "none"}),
    ("spiral-path-nav", {"feedforward": 0.5, "solve_period": 0.02}),
)


def warm(duration: float = 0.5) -> list[tuple[str, float]]:
    """Fly each of ``RUNS`` for ``duration`` s on the fast engine and a robust trial's lanes
    (two conditions of ``spiral-path-real``, a narrow group, and nine, a wide one); the
    seconds each took, compilation included."""
    from sim_core import get_scenario, realism, simulate
    from sim_core.simulate import simulate_conditions

    out: list[tuple[str, float]] = []
    for name, changes in RUNS:
        t0 = time.perf_counter()
        sc = get_scenario(name, duration=duration, **changes)
        simulate(sc, engine="fast")
        label = name + "".join(f" {k}={v}" for k, v in changes.items())
        out.append((label, time.perf_counter() - t0))
    t0 = time.perf_counter()
    base = get_scenario("spiral-path-real", duration=duration)
    lanes = [
        base.with_overrides(noise_seed=1),
        base.with_overrides(noise_seed=2, perturb={"X_u": 1.2}, current=(0.1, 0.0, 0.0)),
    ]
    simulate_conditions(lanes, base.paper_gains, engine="fast")
    out.append(("lanes: 2 conditions of spiral-path-real", time.perf_counter() - t0))
    t0 = time.perf_counter()
    wide = [base.with_overrides(noise_seed=s) for s in range(1, 10)]
    simulate_conditions(wide, base.paper_gains, engine="fast")
    out.append(("lanes: 9 conditions (a wide group)", time.perf_counter() - t0))
    t0 = time.perf_counter()
    realism.led(np.ones((3, 6)), np.ones(6))
    out.append(("the command sent with a lead", time.perf_counter() - t0))
    t0 = time.perf_counter()
    _warm_identification()
    out.append(("identification's output-error kernels", time.perf_counter() - t0))
    return out


def _warm_identification() -> None:
    """One tiny output-error fit (``sim_core.output_error``): its kernels compile in ~30 s."""
    from sim_core import output_error as oe
    from sim_core.identify import PARAMETERS, parameter_values
    from sim_core.vehicle import load_params

    p = load_params("bluerov2-heavy-box")
    theta = np.array([parameter_values(p)[n] for n in PARAMETERS])
    n = 40
    meas = np.zeros((n, 9))
    tau = np.zeros((n, 6))
    tau[:, 0] = np.sin(np.arange(n) * 0.3)
    seg = oe.cut(meas, tau, 0.05, 1.0)
    rigid = np.array([p.m, p.m, p.m, *p.inertia])
    oe.refine(seg, theta, rigid, ("X_u",), np.zeros((len(seg.starts), 9)), max_nfev=2)


def main() -> None:
    """Warm the cache and say what took how long."""
    start = time.perf_counter()
    for label, seconds in warm():
        print(f"{seconds:7.2f} s  {label}")
    print(f"{time.perf_counter() - start:7.2f} s  in all (the fast engine's kernels are cached)")


if __name__ == "__main__":
    main()
