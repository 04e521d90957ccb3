"""Adversarial robust studies against nominal ones of the same cost (issue #43's benchmark).

    python benchmarks/adversarial.py                 # both -nav scenarios, seeds 1..6
    python benchmarks/adversarial.py --scenarios station-nav --seeds 1 --trials 12 \\
        --held-out 20 --worst 8 --json              # a look

For every scenario and seed, two studies of the filter and command groups with the gains
(TPE, one process each, so that a seed gives the same study exactly):

- **robust**: K = ``--k`` conditions drawn from the seed, the Wilcoxon pruner, and
  adversarial conditions (``--every``, ``--budget``, ``--max-added``: a search of the
  conditions' space for the current best's worst case, added to the set every later trial
  flies; ``tuner.adversary``), over the robust default space (``tuner.space.ROBUST_SPACE``);
- **nominal**: the same space and groups, one run per trial, given as many trials as the
  robust study flew condition runs (its trials' and its searches', in whole horizons).

Both bests are then certified on the same ``--held-out`` conditions (seed 1000 + seed) with
the certification's worst-case search (``--worst`` runs, the same draws for both). Printed
per pair: p99 position on the held-out conditions, the worst case found (position), and the
costs; the issue's check: the robust set wins on the worst case in at least 5 of 6 seeds.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="spiral-path-nav,station-nav")
    ap.add_argument("--seeds", type=int, default=6, help="pairs per scenario (seeds 1..N)")
    ap.add_argument("--trials", type=int, default=80, help="the robust studies' trials")
    ap.add_argument("--k", type=int, default=8, help="conditions drawn per robust study")
    ap.add_argument("--every", type=int, default=15)
    ap.add_argument("--budget", type=int, default=16)
    ap.add_argument("--max-added", type=int, default=4)
    ap.add_argument("--held-out", type=int, default=1000)
    ap.add_argument("--worst", type=int, default=32, help="the certification's search runs")
    ap.add_argument("--jobs", type=int, default=2, help="pairs run at once")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.trials < 4 or not 1 <= a.seeds <= 20 or not 1 <= a.k <= 256 or a.jobs < 1:
        ap.error("--trials at least 4, --seeds 1..20, --k 1..256, --jobs at least 1")
    if not 2 <= a.worst <= 1024 or not 1 <= a.held_out <= 100_000:
        ap.error("--worst 2..1024, --held-out 1..100000")
    return a


def _study(body: dict[str, Any], url: str) -> Any:
    import optuna

    from tuner.study import StudySpec, open_tuning, run_tuning

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    tuning = open_tuning(StudySpec.parse(body), url)
    run_tuning(tuning)
    return tuning


def pair(scenario: str, seed: int, a: argparse.Namespace) -> dict[str, Any]:
    """One robust study, its nominal twin of the same cost, both certified."""
    from tuner import storage as st
    from tuner.certify import certify
    from tuner.space import ROBUST_SPACE
    from tuner.study import added_conditions, chosen_trial

    common = {
        "scenarios": [scenario],
        "groups": ["filter", "command"],
        "sampler": "tpe",
        "seed": seed,
        "space": dict(ROBUST_SPACE),
    }
    adversarial = {"every": a.every, "budget": a.budget, "max_added": a.max_added}
    with tempfile.TemporaryDirectory() as d:
        url = f"sqlite:///{Path(d) / 'studies.db'}"
        t0 = time.perf_counter()
        robust = _study(
            {
                **common,
                "name": "robust",
                "n_trials": a.trials,
                "pruner": "wilcoxon",
                "conditions": {"k": a.k, "adversarial": adversarial},
            },
            url,
        )
        t_robust = time.perf_counter() - t0
        trials = robust.study.get_trials(deepcopy=False)
        found = added_conditions(robust.study)
        runs = sum(float(t.user_attrs.get(st.CONDITION_RUNS, 0.0)) for t in trials)
        search_runs = sum(f["runs"] for f in found)
        cost = runs + search_runs
        t0 = time.perf_counter()
        nominal = _study({**common, "name": "nominal", "n_trials": max(2, round(cost))}, url)
        t_nominal = time.perf_counter() - t0
        best = {"robust": chosen_trial(robust.study), "nominal": chosen_trial(nominal.study)}
        sc = robust.objective.scenarios[0]
        t0 = time.perf_counter()
        cert = certify(
            {k: st.trial_candidate(t) for k, t in best.items() if t is not None},
            sc,
            n=a.held_out,
            seed=1000 + seed,
            worst_case=a.worst,
        ).to_json()
        t_cert = time.perf_counter() - t0
    row: dict[str, Any] = {
        "scenario": scenario,
        "seed": seed,
        "robust_condition_runs": round(runs, 1),
        "robust_search_runs": search_runs,
        "nominal_trials": max(2, round(cost)),
        "added": len(found),
        "seconds": {
            "robust": round(t_robust, 1),
            "nominal": round(t_nominal, 1),
            "certify": round(t_cert, 1),
        },
    }
    for k in ("robust", "nominal"):
        g, t = cert["gains"].get(k), best[k]
        if g is None or t is None:
            row[k] = None
            continue
        w = g["worst_case"]
        row[k] = {
            "trial": t.number,
            "p99_position": g["metrics"]["position"]["p99"],
            "p99_yaw": g["metrics"]["yaw"]["p99"],
            "diverged": g["diverged"],
            "worst_position": None if w["diverged"] else w["position"],
            "worst_diverged": w["diverged"],
        }
    r, n = row["robust"], row["nominal"]
    row["robust_wins_worst"] = bool(
        r and n and not r["worst_diverged"]
        and (n["worst_diverged"] or r["worst_position"] < n["worst_position"])
    )  # fmt: skip
    row["robust_wins_p99"] = bool(r and n and r["p99_position"] < n["p99_position"])
    return row


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    t_all = time.perf_counter()
    scenarios = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    jobs = [(sc, seed) for sc in scenarios for seed in range(1, a.seeds + 1)]
    with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(pair, sc, seed, a) for sc, seed in jobs]
        rows = []
        for f in futures:
            row = f.result()
            rows.append(row)
            if not a.json:
                r, n = row["robust"], row["nominal"]
                print(
                    f"{row['scenario']} seed {row['seed']}: worst case found robust "
                    f"{r['worst_position']} m, nominal {n['worst_position']} m; p99 robust "
                    f"{r['p99_position']:.4f}, nominal {n['p99_position']:.4f} m; cost "
                    f"{row['robust_condition_runs'] + row['robust_search_runs']:.0f} runs "
                    f"({row['added']} added)",
                    flush=True,
                )
    summary = {
        sc: {
            "robust_wins_worst": sum(r["robust_wins_worst"] for r in rows if r["scenario"] == sc),
            "robust_wins_p99": sum(r["robust_wins_p99"] for r in rows if r["scenario"] == sc),
            "pairs": sum(r["scenario"] == sc for r in rows),
        }
        for sc in scenarios
    }
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "settings": {k: v for k, v in vars(a).items() if k != "json"},
        "rows": rows,
        "summary": summary,
        "seconds": round(time.perf_counter() - t_all, 1),
    }
    if a.json:
        print(json.dumps(out))
    else:
        for sc, s in summary.items():
            print(
                f"{sc}: robust wins on the worst case in {s['robust_wins_worst']} of "
                f"{s['pairs']}, on p99 position in {s['robust_wins_p99']}"
            )
        print(f"done in {out['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
