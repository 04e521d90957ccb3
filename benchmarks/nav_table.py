"""The loops side by side: raw sensors, the filter, the filter and the lead command, and with
the model's feedforward, each with the paper's gains and with tuned ones, on the same
held-out conditions.

For each loop and gain set: ``certify``'s figures on ``--conditions`` held-out conditions
(seed 1001; plants, noise seeds and currents drawn as a robust study draws them): the p99
and worst position and yaw errors, the median command and applied variation (largest
linear axis, N/s), and the median share of saturated steps. The tuned sets are gains files
(``--tuned LABEL=FILE.yaml``, e.g. a study's export: its ``filter:`` and ``command:``
sections are flown where the loop has them).

    python benchmarks/nav_table.py --tuned robust=docs/tuned/spiral-path-nav-robust.yaml
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from sim_core import get_scenario
from sim_core.simulate import simulate_conditions
from tuner.candidate import Candidate, load_candidate
from tuner.certify import figures
from tuner.conditions import ConditionsSpec, draw

#: The loops, each a scenario (``{base}`` the spiral or the station), the overrides before a
#: candidate's groups are applied, and those after them (what the loop does not have).
LOOPS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "raw sensors (-real)": (
        "{base}-real",
        {},
        {"estimator": "none", "command": "plain", "feedforward": 0.0},
    ),
    "typical sensors, EKF (plain command)": (
        "{base}-nav",
        {},
        {"command": "plain", "feedforward": 0.0},
    ),
    "typical sensors, EKF and lead (-nav)": ("{base}-nav", {}, {"feedforward": 0.0}),
    # The whole feedforward for gains alone; a tuned command group's own share otherwise.
    "typical sensors, EKF, lead and feedforward": ("{base}-nav", {"feedforward": 1.0}, {}),
}


def _row(
    name: str, over: dict[str, Any], post: dict[str, Any], cand: Candidate, n: int
) -> dict[str, float]:
    sc = get_scenario(name).with_overrides(**over)
    conds = draw(ConditionsSpec(), 1001, n)
    variants = [cand.adjust(sc.with_overrides(**c.overrides())) for c in conds]
    # A loop without the filter, the lead or the feedforward ignores those groups' settings.
    variants = [v.with_overrides(**post) for v in variants]
    runs = simulate_conditions(variants, cand.gains)
    figs = [figures(r.summary()) for r in runs if not r.diverged]
    sat = [r.metrics.saturated_fraction for r in runs if not r.diverged]

    def q(metric: str, p: float) -> float:
        return float(np.percentile([f[metric] for f in figs], p)) if figs else float("nan")

    return {
        "position_p99": q("position", 99),
        "position_worst": q("position", 100),
        "yaw_p99": q("yaw", 99),
        "variation_median": q("variation", 50),
        "applied_variation_median": q("applied_variation", 50),
        "saturated_median": float(np.median(sat)) if sat else float("nan"),
        "diverged": len(runs) - len(figs),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="spiral-path", help="spiral-path or station")
    ap.add_argument("--conditions", type=int, default=64)
    ap.add_argument("--tuned", action="append", default=[], metavar="LABEL=FILE.yaml")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    nav = get_scenario(f"{args.base}-nav")
    sets: dict[str, Candidate] = {"paper": Candidate(nav.paper_gains)}
    for item in args.tuned:
        label, _, path = item.partition("=")
        sets[label] = load_candidate(path)
    out: dict[str, Any] = {}
    for loop, (pattern, over, post) in LOOPS.items():
        for label, cand in sets.items():
            print(f"{loop} / {label} ...", file=sys.stderr)
            out[f"{loop} / {label}"] = _row(
                pattern.format(base=args.base), over, post, cand, args.conditions
            )
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        "| loop / gains | position p99 / worst, m | yaw p99, rad | command variation, kN/s "
        "| applied variation, kN/s | saturated steps |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for key, r in out.items():
        print(
            f"| {key} | {r['position_p99']:.3f} / {r['position_worst']:.3f} | {r['yaw_p99']:.3f} "
            f"| {r['variation_median'] / 1e3:.1f} | {r['applied_variation_median'] / 1e3:.2f} "
            f"| {r['saturated_median']:.0%} |"
        )


if __name__ == "__main__":
    main()
