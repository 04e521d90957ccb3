"""How far can diagonal Q/R weights go in the realistic loop? A search for the floor.

The robust-tuning issue asks for gains whose p99 position error is at most a quarter of the
paper's gains' on ``spiral-path-real``. This script asks the prior question: does any
diagonal Q/R reach that on a handful of conditions? It runs one seeded Optuna search (TPE,
multivariate, or CMA-ES) in this process on K conditions of the study's default ranges,
scoring each candidate by its worst condition (``aggregate worst``) with the tracking error
alone (``--attitude`` adds the attitude term), failures scored 100, no pruning; and a sweep
that scales the paper's position and velocity weights. It prints the best worst-case
position and yaw errors found against the paper's (``--json``: one object).

    python benchmarks/robust_reach.py                        # TPE, K = 2, 700 candidates
    python benchmarks/robust_reach.py --sampler cmaes --k 4 --trials 400 --attitude 0.5
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import optuna  # noqa: E402

from sim_core import Gains, get_scenario  # noqa: E402
from tuner.conditions import ConditionsSpec, draw  # noqa: E402
from tuner.objective import ObjectiveSpec, ObjectiveWeights, SdreObjective  # noqa: E402
from tuner.space import SearchSpace  # noqa: E402


def _worst(metrics: dict[str, Any]) -> dict[str, float]:
    c = metrics["conditions"]
    return {
        "position": max(x["position"] for x in c),
        "yaw": max(x["yaw"] for x in c),
        "variation_median": float(np.median([x["variation"] for x in c])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="spiral-path-real")
    ap.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe")
    ap.add_argument("--k", type=int, default=2, help="conditions per candidate")
    ap.add_argument("--trials", type=int, default=700)
    ap.add_argument("--attitude", type=float, default=0.0, help="weight of the attitude term")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sc = get_scenario(args.scenario)
    base = sc.paper_gains
    weights = ObjectiveWeights(
        error=1.0, attitude=args.attitude, iae=0.0, energy=0.0, peak=0.0, saturation=0.0
    )
    spec = ObjectiveSpec(weights=weights, failure_value=100.0, checkpoints=0)
    conds = draw(ConditionsSpec(k=args.k), seed=args.seed)
    obj = SdreObjective([sc], spec, conditions=conds, aggregation=("worst", 1.0))
    space = SearchSpace.build(base)

    def figures(g: Gains) -> dict[str, Any]:
        ev = obj.evaluate(g)
        if ev.failure or not ev.values:
            return {"failed": True}
        return {"failed": False, "value": ev.values[0], **_worst(ev.metrics[sc.name])}

    paper = figures(base)
    sweep = []
    for fp, fv in itertools.product((0.01, 0.1, 1.0, 10.0, 100.0), (0.1, 1.0, 10.0)):
        q = np.array(base.q)
        q[[0, 2, 4]] *= fp  # x, y, z
        q[[1, 3, 5]] *= fv  # their rates
        sweep.append({"position_x": fp, "velocity_x": fv, **figures(Gains(tuple(q), base.r))})
    sampler: optuna.samplers.BaseSampler = (
        optuna.samplers.TPESampler(seed=args.seed, multivariate=True)
        if args.sampler == "tpe"
        else optuna.samplers.CmaEsSampler(seed=args.seed)
    )
    study = optuna.create_study(sampler=sampler)
    study.enqueue_trial(space.params_for(base))
    found: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def objective(trial: optuna.Trial) -> float:
        g = space.suggest(trial).gains  # the gains alone: this search has no extra groups
        f = figures(g)
        if f["failed"]:
            return 100.0
        found.append({"number": trial.number, **f, "q": list(g.q), "r": list(g.r)})
        return float(f["value"])

    study.optimize(objective, n_trials=args.trials)
    elapsed = time.perf_counter() - t0
    best = min(found, key=lambda f: f["position"])
    report = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "scenario": sc.name,
        "sampler": args.sampler,
        "k": args.k,
        "trials": args.trials,
        "ran": len(found),
        "seconds": elapsed,
        "paper": paper,
        "best_position": best,
        "best_position_over_paper": best["position"] / paper["position"],
        "target_position": 0.25 * paper["position"],
        "sweep": sweep,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(
        f"{sc.name}, {args.k} conditions, worst case, {args.sampler} x {args.trials} "
        f"({len(found)} ran, {elapsed:.0f} s):"
    )
    print(f"  paper: position {paper['position']:.4f} m, yaw {paper['yaw']:.4f} rad")
    print(
        f"  best found: position {best['position']:.4f} m ({report['best_position_over_paper']:.2f}"
        f" x paper; the issue's target is {report['target_position']:.4f} m), yaw "
        f"{best['yaw']:.4f} rad, median variation {best['variation_median'] / 1e3:.1f} kN/s"
    )
    print("  the paper's weights scaled (position x, velocity x): position, yaw")
    for s in sweep:
        txt = "failed" if s["failed"] else f"{s['position']:.4f} m, {s['yaw']:.4f} rad"
        print(f"    x{s['position_x']:<6g} x{s['velocity_x']:<6g} {txt}")


if __name__ == "__main__":
    main()
