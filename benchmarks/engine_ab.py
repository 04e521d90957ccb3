"""The fast engine of two checkouts, A/B, interleaved: which one is faster, and by how much.

    python benchmarks/engine_ab.py --a ../old-checkout --b .            # table
    python benchmarks/engine_ab.py --a ../old --b . --rounds 5 --json   # machine-readable

This machine's speed drifts by 10-20 % from minute to minute (``engine_speed.py`` says how it
was measured), so two benchmark runs one after the other can differ by more than a change
does. Here each round runs A and then B, each in a fresh process on one core (BLAS and numba
threads set to 1) with the checkout first on ``sys.path``, and each process measures the four
figures the engine benchmark reports, the median of ``--repeats`` runs each, after a warm-up
(compilation excluded):

- ``single_ms``: one 60 s ``spiral`` run (the ideal loop);
- ``batch_ms_per_run``: a batch of 16 ``station-dist`` runs (``simulate_batch``), per run;
- ``realistic_ms``: one 60 s ``spiral-path-real`` run (sensors, delay, lag, rate limit);
- ``lanes_ms``: the paper's gains on K = 16 conditions of ``spiral-path-real``
  (``simulate_conditions``: two lockstep groups of 8).

The B/A ratio of each figure is the median over rounds of each round's ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

_MEASURE = r"""
import json, statistics, sys, time
from sim_core import get_scenario, simulate
from sim_core.simulate import simulate_batch, simulate_conditions
from tuner.conditions import ConditionsSpec, draw

reps = int(sys.argv[1])

def median_s(fn):
    fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)

spiral = get_scenario("spiral")
station = get_scenario("station-dist")
real = get_scenario("spiral-path-real")
variants = [real.with_overrides(**c.overrides()) for c in draw(ConditionsSpec(k=16), 0)]
batch = [station.paper_gains] * 16
print(json.dumps({
    "single_ms": 1e3 * median_s(lambda: simulate(spiral)),
    "batch_ms_per_run": 1e3 * median_s(lambda: simulate_batch(station, batch)) / 16,
    "realistic_ms": 1e3 * median_s(lambda: simulate(real)),
    "lanes_ms": 1e3 * median_s(lambda: simulate_conditions(variants, real.paper_gains)),
}))
"""


def _measure(checkout: Path, repeats: int) -> dict[str, float]:
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = "1"
    env["PYTHONPATH"] = str(checkout)
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(repeats)],
        cwd=checkout,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if out.returncode != 0:
        raise SystemExit(f"engine_ab: {checkout}: {out.stderr.strip().splitlines()[-1]}")
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="checkout A (the baseline)")
    ap.add_argument("--b", type=Path, required=True, help="checkout B (the change)")
    ap.add_argument("--rounds", type=int, default=3, help="A then B, this many times")
    ap.add_argument("--repeats", type=int, default=5, help="runs per figure and process")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    for p in (args.a, args.b):
        if not (p / "sim_core").is_dir():
            ap.error(f"{p} is not a checkout of sdre-tune (no sim_core/ in it)")
    if args.rounds < 1 or args.repeats < 1:
        ap.error("--rounds and --repeats must be at least 1")
    rounds: list[dict[str, dict[str, float]]] = []
    for _ in range(args.rounds):
        rounds.append({"a": _measure(args.a, args.repeats), "b": _measure(args.b, args.repeats)})
    keys = list(rounds[0]["a"])
    summary: dict[str, Any] = {
        "rounds": args.rounds,
        "repeats": args.repeats,
        "a": str(args.a.resolve()),
        "b": str(args.b.resolve()),
        "figures": {
            k: {
                "a": statistics.median(r["a"][k] for r in rounds),
                "b": statistics.median(r["b"][k] for r in rounds),
                "b_over_a": statistics.median(r["b"][k] / r["a"][k] for r in rounds),
                "b_over_a_min_max": [
                    min(r["b"][k] / r["a"][k] for r in rounds),
                    max(r["b"][k] / r["a"][k] for r in rounds),
                ],
            }
            for k in keys
        },
        "per_round": rounds,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"A = {summary['a']}\nB = {summary['b']}\n{args.rounds} rounds, A then B")
    print(f"{'figure':<18} {'A':>9} {'B':>9} {'B/A':>7}  (min-max)")
    for k, f in summary["figures"].items():
        lo, hi = f["b_over_a_min_max"]
        print(f"{k:<18} {f['a']:9.2f} {f['b']:9.2f} {f['b_over_a']:7.3f}  ({lo:.3f}-{hi:.3f})")


if __name__ == "__main__":
    main()
