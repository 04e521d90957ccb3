"""How many trials a robust study launched with the form's defaults fails (issue #43).

    python benchmarks/robust_defaults.py                       # both -nav scenarios, seeds 1..3
    python benchmarks/robust_defaults.py --scenarios spiral-path-nav --seeds 1 --trials 10 --json

The study is the one a new user launches from the dashboard's form: a scenario, the filter
and command groups, TPE, ``--trials`` trials, K = 8 conditions, the Wilcoxon pruner, every
other setting at its default (the spec the form sends: ``tuner.study.StudySpec``, whose robust
default space is ``tuner.space.ROBUST_SPACE``). ``--space nominal`` runs it over the nominal
study's default space instead (x/÷1000), for the comparison. One process per study, a seed
each, so that a seed gives the same study exactly. Printed per study: complete, pruned and
failed trials (a failure: too stiff or diverged on some condition), and the seconds.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--scenarios",
        default="spiral-path-nav,station-nav",
        help="scenario names or mission files (.yaml), comma-separated",
    )
    ap.add_argument("--seeds", type=int, default=3, help="studies per scenario (seeds 1..N)")
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--k", type=int, default=8, help="conditions per candidate")
    ap.add_argument("--space", choices=["robust", "nominal"], default="robust")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.trials < 2 or not 1 <= a.seeds <= 20 or not 1 <= a.k <= 256:
        ap.error("--trials at least 2, --seeds 1..20, --k 1..256")
    return a


def study(scenario: str, seed: int, a: argparse.Namespace, url: str) -> dict[str, Any]:
    """One form-default robust study; its trials' states and seconds."""
    import optuna

    from tuner import storage as st
    from tuner.study import StudySpec, open_tuning, run_tuning

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    from tuner.missions import mission_from_file

    # A name ending in .yaml is a mission file (a vehicle and mission no issue names).
    mission = [mission_from_file(scenario)] if scenario.endswith(".yaml") else []
    body: dict[str, Any] = {
        "name": f"{Path(scenario).stem}-{seed}",
        "scenarios": [] if mission else [scenario],
        "missions": mission,
        "groups": ["filter", "command"],
        "sampler": "tpe",
        "n_trials": a.trials,
        "seed": seed,
        "conditions": {"k": a.k},
        "pruner": "wilcoxon",
    }
    if a.space == "nominal":
        body["space"] = {"factor": 1000.0, "scale": None}
    spec = StudySpec.parse(body)
    t0 = time.perf_counter()
    tuning = open_tuning(spec, url)
    run_tuning(tuning)
    counts = {"complete": 0, "pruned": 0, "failed": 0}
    for t in tuning.study.get_trials(deepcopy=False):
        if st.is_failure(t) or t.state.name == "FAIL":
            counts["failed"] += 1
        elif t.state.name == "PRUNED":
            counts["pruned"] += 1
        else:
            counts["complete"] += 1
    return {
        "scenario": scenario,
        "seed": seed,
        **counts,
        "space": spec.space.model_dump(mode="json", include={"factor", "scale"}),
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        url = f"sqlite:///{Path(d) / 'studies.db'}"
        for scenario in [s.strip() for s in a.scenarios.split(",") if s.strip()]:
            for seed in range(1, a.seeds + 1):
                row = study(scenario, seed, a, url)
                rows.append(row)
                if not a.json:
                    print(
                        f"{scenario} seed {seed}: {row['complete']} complete, {row['pruned']} "
                        f"pruned, {row['failed']} failed of {a.trials} ({row['seconds']} s)",
                        flush=True,
                    )
    worst = max(r["failed"] for r in rows) / a.trials
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "settings": {"trials": a.trials, "k": a.k, "space": a.space, "seeds": a.seeds},
        "rows": rows,
        "worst_failed_share": round(worst, 3),
        "met": worst <= 0.1,
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(
            f"worst share failed: {worst:.1%} (target at most 10 %: "
            f"{'met' if out['met'] else 'not met'})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
