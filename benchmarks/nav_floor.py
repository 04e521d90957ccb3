"""Where the position error of the ``-nav`` loop comes from: the controller, the thrusters, or
what the navigation filter can know.

For each gain set (the paper's; the paper's with its position weights times 100, 300 and
1000, the stiff direction of the issue's probe; any ``--tuned LABEL=FILE.yaml``) and each
loop, ``certify``'s figures on ``--conditions`` held-out conditions (seed 1001, drawn as a
robust study draws them: plants, currents and noise seeds):

- ``perfect state``: the ``-nav`` loop (delay, lag, lead, disturbance) with the controller
  fed the true state: the floor of the controller and the thrusters, no sensor at all;
- ``EKF, <suite>``: the ``-nav`` loop's EKF on ``typical`` sensors, then on suites whose USBL
  fixes are more frequent or more precise (a TOML suite written for the run), so the share of
  the error that is the position fix shows as the fix improves.

Printed per row: p99 and worst position error (m), p99 of the filter's own max position
error (m: what it could not know), the median share of saturated steps.

    python benchmarks/nav_floor.py --conditions 64 \
        --tuned robust=docs/tuned/spiral-path-nav-robust.yaml
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sim_core import Scenario, get_scenario
from sim_core.simulate import simulate_conditions
from tuner.candidate import Candidate, load_candidate
from tuner.certify import figures
from tuner.conditions import ConditionsSpec, draw

#: USBL variants beside ``typical`` (1 Hz, 2 cm floor, 0.1 % of the slant range): a sensors
#: file's ``[usbl]`` table each.
SUITES: dict[str, dict[str, float]] = {
    "typical (USBL 1 Hz, 2 cm)": {},
    "USBL 4 Hz, 2 cm": {"rate": 4.0},
    "USBL 1 Hz, 5 mm": {"sigma_min": 0.005, "sigma_range": 0.0},
    "USBL 4 Hz, 5 mm": {"rate": 4.0, "sigma_min": 0.005, "sigma_range": 0.0},
}


def _stiff(base: Candidate, factor: float) -> Candidate:
    """The paper's gains with the position weights (x, y, z) times ``factor``."""
    q = list(base.gains.q)
    for i in (0, 2, 4):
        q[i] *= factor
    return Candidate(type(base.gains)(q=tuple(q), r=base.gains.r))


def _suite_file(folder: Path, name: str, usbl: dict[str, float]) -> str | None:
    if not usbl:
        return "typical"
    path = folder / (name.replace(" ", "_").replace(",", "") + ".toml")
    body = "\n".join(f"{k} = {v!r}" for k, v in usbl.items())
    path.write_text(f"[usbl]\n{body}\n", encoding="utf-8")
    return str(path)


def _row(variants: list[Scenario], cand: Candidate) -> dict[str, float]:
    runs = simulate_conditions(variants, cand.gains)
    ok = [r for r in runs if not r.diverged]
    figs = [figures(r.summary()) for r in ok]
    est = [
        r.summary()["estimation_error"]["pos"]["max"]
        for r in ok
        if r.summary().get("estimation_error") is not None
    ]

    def q(values: list[float], p: float) -> float:
        return float(np.percentile(values, p)) if values else float("nan")

    return {
        "position_p99": q([f["position"] for f in figs], 99),
        "position_worst": q([f["position"] for f in figs], 100),
        "estimate_p99": q(est, 99),
        "saturated_median": q([r.metrics.saturated_fraction for r in ok], 50),
        "diverged": len(runs) - len(ok),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="spiral-path", help="spiral-path or station")
    ap.add_argument("--conditions", type=int, default=64)
    ap.add_argument("--tuned", action="append", default=[], metavar="LABEL=FILE.yaml")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    nav = get_scenario(f"{args.base}-nav")
    paper = Candidate(nav.paper_gains)
    sets: dict[str, Candidate] = {"paper": paper}
    for f in (100, 300, 1000):
        sets[f"paper, position weights x{f}"] = _stiff(paper, f)
    for item in args.tuned:
        label, _, path = item.partition("=")
        sets[label] = load_candidate(path)
    conds = draw(ConditionsSpec(), 1001, args.conditions)
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        loops: dict[str, dict[str, Any]] = {
            "perfect state": {"sensor_suite": None, "estimator": "none"}
        }
        for name, usbl in SUITES.items():
            loops[f"EKF, {name}"] = {"sensor_suite": _suite_file(Path(tmp), name, usbl)}
        for label, cand in sets.items():
            for loop, over in loops.items():
                print(f"{label} / {loop} ...", file=sys.stderr)
                # The loop's own switches win over a gains file's groups (its filter's
                # settings are kept where the loop has a filter).
                variants = [
                    cand.adjust(nav.with_overrides(**c.overrides())).with_overrides(**over)
                    for c in conds
                ]
                out[f"{label} / {loop}"] = _row(variants, cand)
    if args.json:
        print(json.dumps({"conditions": args.conditions, "rows": out}, indent=2))
        return
    print(
        "| gains / loop | position p99 / worst, m | filter's position error p99, m "
        "| saturated steps |"
    )
    print("| --- | --- | --- | --- |")
    for key, r in out.items():
        est = "-" if r["estimate_p99"] != r["estimate_p99"] else f"{r['estimate_p99']:.4f}"
        print(
            f"| {key} | {r['position_p99']:.4f} / {r['position_worst']:.4f} | {est} "
            f"| {r['saturated_median']:.0%} |"
        )


if __name__ == "__main__":
    main()
