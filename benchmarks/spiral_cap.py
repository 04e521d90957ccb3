"""How small can the limits-off spiral's error get under a cap on the peak force?

One in-memory Optuna study on ``spiral`` (no pruning): the objective is the normalized max
position error (``--objective error``) or the larger of it and half the attitude error
(``--objective max``), plus 20 per unit of normalized peak effort above ``--cap`` times the
paper's. Prints the best trial's errors, peak force and energy (``--json`` for JSON).

    python benchmarks/spiral_cap.py --cap 5 --sampler tpe --trials 800
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

import optuna

from sim_core import get_scenario
from tuner.objective import ObjectiveSpec, SdreObjective
from tuner.space import SearchSpace


def run(cap: float, sampler: str, trials: int, objective: str, seed: int) -> dict[str, Any]:
    """One study; returns the best trial's figures."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    sc = get_scenario("spiral")
    obj = SdreObjective([sc], ObjectiveSpec(checkpoints=0))
    space = SearchSpace.build(sc.paper_gains)

    def f(trial: optuna.Trial) -> float:
        ev = obj.evaluate(space.suggest(trial))
        if ev.values is None:
            return 1e3  # diverged or too stiff
        n = ev.normalized["spiral"]
        m = ev.metrics["spiral"]
        trial.set_user_attr("max_error", m["max_error"])
        trial.set_user_attr("peak_force", max(m["peak_tau"][:3]))
        trial.set_user_attr("energy", m["energy"])
        err = n["error"] if objective == "error" else max(n["error"], 0.5 * n["attitude"])
        return float(err + 20.0 * max(0.0, n["peak"] - cap))

    samplers: dict[str, Callable[[], optuna.samplers.BaseSampler]] = {
        "tpe": lambda: optuna.samplers.TPESampler(seed=seed, multivariate=True),
        "cmaes": lambda: optuna.samplers.CmaEsSampler(seed=seed),
    }
    study = optuna.create_study(sampler=samplers[sampler]())
    study.enqueue_trial(space.params_for(sc.paper_gains))
    study.optimize(f, n_trials=trials)
    b = study.best_trial
    return {
        "cap": cap,
        "sampler": sampler,
        "objective": objective,
        "trials": trials,
        "seed": seed,
        "best_trial": b.number,
        "value": b.value,
        **b.user_attrs,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cap", type=float, default=5.0)
    ap.add_argument("--sampler", choices=["tpe", "cmaes"], default="tpe")
    ap.add_argument("--trials", type=int, default=800)
    ap.add_argument("--objective", choices=["error", "max"], default="error")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = run(a.cap, a.sampler, a.trials, a.objective, a.seed)
    if a.json:
        print(json.dumps(out))
        return
    e = out["max_error"]
    print(
        f"cap {a.cap:g}, {a.sampler}, {a.objective}, {a.trials} trials: trial {out['best_trial']}"
        f" x {e['x']:.4f} y {e['y']:.4f} z {e['z']:.4f} m, peak {out['peak_force']:.0f} N,"
        f" energy {out['energy']:.3g}"
    )


if __name__ == "__main__":
    main()
