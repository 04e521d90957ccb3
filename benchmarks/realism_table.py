"""What the realistic loop does to hand-tuned and machine-tuned gains (the README's table).

Runs, on the fast engine, the paper's gains and two tuned gain sets, each on its scenario,
under each effect of ``sim_core.realism`` alone and all together:

- the best ``hill`` gains of the README's 300-trial sampler table on ``spiral-path``
  (from ``docs/results/samplers/samplers.json``) against the paper's gains on ``spiral-path``;
- the peak-capped TPE gains of ``docs/tuned/spiral-peakcap5.yaml`` on ``spiral`` (limits off,
  where they were tuned) against the paper's gains on ``spiral``.

For each: the largest x, y, z error and the yaw error over the steady-state window, and the
largest over X, Y, Z of the sent command's and the applied force's total variation per second
(kN/s). Model mismatch is the worst of 8 plants drawn from added mass +-20 %, damping
+-30 %, inertia +-10 %, buoyancy +-1 % (seed 0).

    python benchmarks/realism_table.py            # markdown table
    python benchmarks/realism_table.py --json     # one JSON object
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from sim_core import Gains, Scenario, get_scenario, load_gains, simulate  # noqa: E402
from sim_core.realism import SENSOR_PRESETS  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

#: The issue's white noise: 1 cm, 1 cm/s, 0.5 deg, 0.5 deg/s.
ISSUE_NOISE = (0.01, 0.01, math.radians(0.5), math.radians(0.5))

EFFECTS: dict[str, dict[str, Any]] = {
    "nothing (the ideal loop)": {},
    "white noise 1 cm, 1 cm/s, 0.5 deg, 0.5 deg/s": {"sensor_noise": ISSUE_NOISE},
    "typical sensors (sim_core.realism)": {"sensor_noise": SENSOR_PRESETS["raw"]},
    "30 ms control delay": {"delay": 0.03},
    "0.1 s thruster lag": {"thruster_lag": 0.1},
    "model mismatch (worst of 8 plants)": {"plants": 8},
    "0.2 m/s current (x)": {"current": (0.2, 0.0, 0.0)},
    "all together: typical sensors, 20 ms, 0.1 s lag, a perturbed plant, 0.2 m/s": {
        "sensor_noise": SENSOR_PRESETS["raw"],
        "delay": 0.02,
        "thruster_lag": 0.1,
        "perturb": {"X_udot": 1.2, "Y_vdot": 0.8, "Y_v": 0.7, "Z_w": 1.3, "buoyancy": 1.01},
        "current": (0.2, 0.0, 0.0),
    },
}


def _plants(n: int, seed: int = 0) -> list[dict[str, float]]:
    """Multipliers of the mismatch draw: added mass +-20 %, damping +-30 %, inertia +-10 %,
    buoyancy +-1 %, uniform."""
    rng = np.random.default_rng(seed)
    groups = {
        0.2: ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot"),
        0.3: (
            "X_u",
            "Y_v",
            "Z_w",
            "K_p",
            "M_q",
            "N_r",
            "X_uu",
            "Y_vv",
            "Z_ww",
            "K_pp",
            "M_qq",
            "N_rr",
        ),
        0.1: ("Ix", "Iy", "Iz"),
        0.01: ("buoyancy",),
    }
    out = []
    for _ in range(n):
        out.append(
            {name: float(1 + rng.uniform(-h, h)) for h, names in groups.items() for name in names}
        )
    return out


def _figures(sc: Scenario, gains: Gains) -> dict[str, Any]:
    r = simulate(sc, gains)
    m = r.metrics
    return {
        "position_m": max(m.max_error[a] for a in ("x", "y", "z")),
        "yaw_rad": m.max_error["psi"],
        "variation_kN_s": max(m.tau_variation[:3]) / 1e3,
        "applied_variation_kN_s": max(m.tau_applied_variation[:3]) / 1e3,
        "diverged": r.diverged,
    }


def _row(sc: Scenario, gains: Gains, effect: dict[str, Any]) -> dict[str, Any]:
    if "plants" in effect:
        runs = [_figures(sc.with_overrides(perturb=p), gains) for p in _plants(effect["plants"])]
        return max(runs, key=lambda f: f["position_m"] if not f["diverged"] else math.inf)
    return _figures(sc.with_overrides(**effect), gains)


def _hill_gains() -> Gains:
    runs = json.loads((ROOT / "docs" / "results" / "samplers" / "samplers.json").read_text())[
        "runs"
    ]
    best = min(
        (r for r in runs if r["sampler"] == "hill" and r["scenario"] == "spiral-path"),
        key=lambda r: r["best_value"],
    )
    return Gains(tuple(best["best_Q"]), tuple(best["best_R"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    cases = [
        ("spiral-path", "paper", None),
        ("spiral-path", "hill (sampler table)", _hill_gains()),
        ("spiral", "paper", None),
        (
            "spiral",
            "tpe, peak capped (docs/tuned)",
            load_gains(ROOT / "docs/tuned/spiral-peakcap5.yaml"),
        ),
    ]
    out: dict[str, Any] = {"machine": platform.machine(), "python": platform.python_version()}
    table: dict[str, dict[str, Any]] = {}
    for scenario, label, gains in cases:
        sc = get_scenario(scenario)
        g = gains if gains is not None else sc.paper_gains
        key = f"{scenario}: {label}"
        print(f"{key} ...", file=sys.stderr)
        table[key] = {effect: _row(sc, g, ov) for effect, ov in EFFECTS.items()}
    out["table"] = table
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for scenario in ("spiral-path", "spiral"):
        keys = [k for k in table if k.startswith(scenario + ":")]
        head = " | ".join(
            f"{k.split(': ', 1)[1]}: position, yaw; variation sent, applied" for k in keys
        )
        print(f"\n{scenario}\n\n| what the loop adds | {head} |")
        print("| --- |" + " --- |" * len(keys))
        for effect in EFFECTS:
            cells = []
            for k in keys:
                f = table[k][effect]
                if f["diverged"]:
                    cells.append("diverged")
                    continue
                cells.append(
                    f"{f['position_m']:.3f} m, {f['yaw_rad']:.3f} rad; "
                    f"{f['variation_kN_s']:.2f}, {f['applied_variation_kN_s']:.2f} kN/s"
                )
            print(f"| {effect} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
