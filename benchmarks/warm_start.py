"""Warm start against cold start on the BlueROV2 survey (issue #43's benchmark).

    python benchmarks/warm_start.py                     # the issue's sizes, seeds 1..5
    python benchmarks/warm_start.py --cold 30 --warm 10 --source-trials 30 --seeds 1 --json

A source study tunes the same vehicle on its other mission (``examples/bluerov2-pile.yaml``,
a descending helix around a pile; ``--source-mission`` for another) for ``--source-trials``
trials. Then, for every seed, two studies of the survey (``examples/bluerov2-survey.yaml``):
a cold one of ``--cold`` trials, and a warm one of ``--warm`` trials started from the
source's ``--n`` best (``warm_start = "source:N"``, ``tuner.starts``). Both use the same
sampler and seed and run in one process each (a seed gives the same study exactly); two
studies run at once (``--jobs``), on one SQLite file.

Printed per seed: the cold study's best after all its trials, the trial count at which the
warm study first reached it (none if it did not within its budget), the warm study's best,
and the trial count at which the cold study first reached that. The issue's check: the
median over the seeds of the warm study's count is at most a third of the cold budget.
Trial counts include the baseline (trial 0) and the enqueued starts.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SURVEY = ROOT / "examples" / "bluerov2-survey.yaml"
PILE = ROOT / "examples" / "bluerov2-pile.yaml"


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", type=int, default=300, help="the cold studies' trials")
    ap.add_argument("--warm", type=int, default=100, help="the warm studies' trials")
    ap.add_argument("--source-trials", type=int, default=300, help="the source study's trials")
    ap.add_argument("--source-mission", default=str(PILE), help="the source's mission file")
    ap.add_argument("--n", type=int, default=10, help="the source's best trials carried")
    ap.add_argument("--seeds", type=int, default=5, help="pairs of studies (seeds 1..N)")
    ap.add_argument("--sampler", default="tpe")
    ap.add_argument("--jobs", type=int, default=2, help="studies run at once")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if min(a.cold, a.warm, a.source_trials) < 2 or not 1 <= a.seeds <= 20 or a.jobs < 1:
        ap.error("trials must be at least 2, --seeds between 1 and 20, --jobs at least 1")
    if not 1 <= a.n < a.warm:
        ap.error("--n must be at least 1 and below --warm")
    return a


def _spec(name: str, mission: Path, trials: int, seed: int, sampler: str, warm: str | None) -> Any:
    from tuner.missions import mission_from_file
    from tuner.study import StudySpec

    return StudySpec.parse(
        {
            "name": name,
            "missions": [mission_from_file(mission)],
            "sampler": sampler,
            "n_trials": trials,
            "seed": seed,
            "warm_start": warm,
        }
    )


def run_study(
    name: str, mission: str, trials: int, seed: int, sampler: str, warm: str | None, url: str
) -> dict[str, Any]:
    """One study, in this process: its values by trial number (inf: pruned or failed), its
    seconds, and its trials' states."""
    import optuna

    from tuner import storage as st
    from tuner.study import open_tuning, run_tuning

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    t0 = time.perf_counter()
    tuning = open_tuning(_spec(name, Path(mission), trials, seed, sampler, warm), url)
    run_tuning(tuning)
    values = []
    states = {"complete": 0, "pruned": 0, "failed": 0}
    for t in sorted(tuning.study.get_trials(deepcopy=False), key=lambda t: t.number):
        ok = t.values is not None and not st.is_failure(t)
        values.append(t.values[0] if ok else math.inf)
        kind = "failed" if st.is_failure(t) or t.state.name == "FAIL" else t.state.name.lower()
        states[kind if kind in states else "failed"] += 1
    return {"values": values, "seconds": round(time.perf_counter() - t0, 1), "states": states}


def reached(values: list[float], target: float) -> int | None:
    """The trial count at which the best so far is at most ``target`` (None: never)."""
    best = math.inf
    for i, v in enumerate(values):
        best = min(best, v)
        if best <= target * (1 + 1e-12):
            return i + 1
    return None


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    t_all = time.perf_counter()
    seeds = list(range(1, a.seeds + 1))
    with tempfile.TemporaryDirectory() as d:
        url = f"sqlite:///{Path(d) / 'studies.db'}"
        source = run_study("source", a.source_mission, a.source_trials, 100, a.sampler, None, url)
        if not a.json:
            print(f"source: {a.source_trials} trials in {source['seconds']} s", flush=True)
        warm = f"source:{a.n}"
        jobs = [
            (f"{kind}-{s}", str(SURVEY), n, s, a.sampler, w, url)
            for s in seeds
            for kind, n, w in (("cold", a.cold, None), ("warm", a.warm, warm))
        ]
        with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as pool:
            futures = {job[0]: pool.submit(run_study, *job) for job in jobs}
            runs = {name: f.result() for name, f in futures.items()}
    rows = []
    for s in seeds:
        cold, hot = runs[f"cold-{s}"], runs[f"warm-{s}"]
        cold_best, warm_best = min(cold["values"]), min(hot["values"])
        row = {
            "seed": s,
            "cold_best": round(cold_best, 6),
            "warm_reaches_cold_best_at": reached(hot["values"], cold_best),
            "warm_best": round(warm_best, 6),
            "cold_reaches_warm_best_at": reached(cold["values"], warm_best),
            "cold_seconds": cold["seconds"],
            "warm_seconds": hot["seconds"],
            "cold_states": cold["states"],
            "warm_states": hot["states"],
        }
        rows.append(row)
        if not a.json:
            w_at = row["warm_reaches_cold_best_at"]
            c_at = row["cold_reaches_warm_best_at"]
            print(
                f"seed {s}: cold best {cold_best:.4f} ({a.cold} trials); warm reached it at "
                f"trial {w_at if w_at else f'- (not in {a.warm})'}; warm best {warm_best:.4f}, "
                f"which the cold study reached at {c_at if c_at else f'- (not in {a.cold})'}",
                flush=True,
            )
    counts = [r["warm_reaches_cold_best_at"] or math.inf for r in rows]
    median = statistics.median(counts)
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "settings": {
            "cold": a.cold,
            "warm": a.warm,
            "source_trials": a.source_trials,
            "source_mission": Path(a.source_mission).name,
            "n": a.n,
            "seeds": seeds,
            "sampler": a.sampler,
        },
        "source_seconds": source["seconds"],
        "source_best": round(min(source["values"]), 6),
        "rows": rows,
        "median_warm_trials_to_cold_best": None if math.isinf(median) else median,
        "target": a.cold / 3,
        "met": median <= a.cold / 3,
        "seconds": round(time.perf_counter() - t_all, 1),
    }
    if a.json:
        print(json.dumps(out))
    else:
        shown = "not reached" if math.isinf(median) else f"{median:g}"
        print(
            f"median trials for the warm study to reach the cold best: {shown} (target "
            f"{a.cold / 3:.0f}: {'met' if out['met'] else 'not met'}); done in "
            f"{out['seconds']:.0f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
