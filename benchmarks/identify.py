"""Identification on hidden vehicles: recovery, interval coverage, the held-back fit and the
time it takes (issue #41's must-show).

    python benchmarks/identify.py                 # 20 hidden vehicles, 5-minute logs
    python benchmarks/identify.py --vehicles 3 --seconds 120 --json

Each hidden vehicle is the bundled BlueROV2 Heavy with each water parameter (added mass,
linear and quadratic damping, W - B, z_b) scaled by a factor drawn in [1/2, 2] from its seed
(``tests/sim_core/test_identify.hidden_vehicle``). The excitation plan of the bundled vehicle
(``sdre-tune identify --plan``) is flown on it by the bundled vehicle's controller in the
navigation loop with the typical sensors (noise seed = the vehicle's seed), logged as
``simulate --save-log`` logs it, and identified from the bundled file as the start
(``sdre-tune identify``'s path). Printed: per vehicle, the parameters within 3 standard
errors and inside their 95 % interval, the held-back part's residual RMS over the noise
(the largest channel's), and the seconds the identification took (after a warm-up fit that
compiles the kernels, as a first run after an install does once); then the totals.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20, help="hidden vehicles (seeds 1..N)")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=300.0, help="the plan's length")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.vehicles < 1:
        ap.error("--vehicles must be at least 1")
    if not 60.0 <= a.seconds <= 3600.0:
        ap.error("--seconds must be between 60 and 3600")
    return a


def one(seed: int, seconds: float, folder: Path) -> dict[str, Any]:
    """Fly, log and identify hidden vehicle ``seed``."""
    from sim_core.identification import identify_vehicle
    from sim_core.identify import parameter_values
    from sim_core.idlog import log_of_run, log_text, parse_log
    from sim_core.idplan import excitation_plan
    from sim_core.mission import scenario_from_mission
    from sim_core.simulate import simulate
    from sim_core.vehicle import load_params, vehicle_toml
    from tests.sim_core.test_identify import hidden_vehicle

    start = load_params("bluerov2-heavy-box")
    hidden = dataclasses.replace(hidden_vehicle(seed), name=f"hidden-{seed}")
    path = folder / f"hidden-{seed}.toml"
    path.write_text(vehicle_toml(hidden), encoding="utf-8")
    plan = excitation_plan(start, "bluerov2-heavy-box", seconds=seconds)
    sc = scenario_from_mission(plan).with_overrides(plant=str(path), noise_seed=seed)
    run = simulate(sc)
    log = parse_log(log_text(log_of_run(run)))  # through the file format, as the CLI reads it
    t0 = time.perf_counter()
    found = identify_vehicle(log, start)
    seconds_taken = time.perf_counter() - t0
    truth = parameter_values(hidden)
    z = [
        (v - truth[n]) / s
        for n, v, s in zip(found.names, found.values, found.std_errors, strict=True)
    ]
    ratio = [r / s for r, s in zip(found.held_out_rms, found.sigma, strict=True) if np.isfinite(r)]
    return {
        "seed": seed,
        "diverged": run.diverged,
        "parameters": len(z),
        "within_3se": int(sum(abs(v) < 3.0 for v in z)),
        "within_95": int(sum(abs(v) < 1.959964 for v in z)),
        "z": [round(float(v), 3) for v in z],
        "held_out_rms_over_noise_max": round(max(ratio), 3),
        "not_identified": [
            n for n, ok in zip(found.names, found.identified, strict=True) if not ok
        ],
        "identify_seconds": round(seconds_taken, 2),
        "evaluations": found.evaluations,
    }


def warm_up(folder: Path) -> float:
    """Identify hidden vehicle 0 from a 1-minute log, untimed in the table: the first fit of
    a process compiles the fit's kernels (or loads them from numba's cache), which a user
    pays once per install, not once per log. Returns its seconds."""
    t0 = time.perf_counter()
    one(0, 60.0, folder)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        first = warm_up(Path(d))
        if not a.json:
            print(f"warm-up (compiles the fit, 1-minute log): {first:.1f} s", flush=True)
        for seed in range(a.first_seed, a.first_seed + a.vehicles):
            r = one(seed, a.seconds, Path(d))
            rows.append(r)
            if not a.json:
                print(
                    f"vehicle {seed:>3}: {r['within_3se']}/{r['parameters']} within 3 SE, "
                    f"{r['within_95']} in the 95 % interval; held-back RMS/noise <= "
                    f"{r['held_out_rms_over_noise_max']:.2f}; identified in "
                    f"{r['identify_seconds']:.1f} s ({r['evaluations']} evaluations)",
                    flush=True,
                )
    n = sum(r["parameters"] for r in rows)
    times = [r["identify_seconds"] for r in rows]
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "vehicles": a.vehicles,
        "log_seconds": a.seconds,
        "parameters": n,
        "within_3se_share": sum(r["within_3se"] for r in rows) / n,
        "coverage_95": sum(r["within_95"] for r in rows) / n,
        "held_out_rms_over_noise_max": max(r["held_out_rms_over_noise_max"] for r in rows),
        "warm_up_seconds": round(first, 2),
        "identify_seconds_median": float(np.median(times)),
        "identify_seconds_max": max(times),
        "runs": rows,
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(
            f"{a.vehicles} vehicles, {n} parameters: {100 * out['within_3se_share']:.1f} % within "
            f"3 SE, 95 % intervals cover {100 * out['coverage_95']:.1f} %; held-back RMS/noise "
            f"<= {out['held_out_rms_over_noise_max']:.2f}; identification "
            f"{out['identify_seconds_median']:.1f} s median, {out['identify_seconds_max']:.1f} s "
            "at most"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
