"""What the controller's Riccati solve period costs and buys: time against tracking.

An SDRE on a vehicle's computer solves its Riccati equation at a period of its own and holds
P between solves (the ``solve_period`` loop setting). For each period this prints the fast
engine's time on the 60 s ``spiral-path`` with the controller a real vehicle runs (every
effect of the realistic loop, the typical multi-rate sensors, the EKF and the lead: the loop
of ``engine_speed.py``'s ``nav_cost_ratio``) over the ideal run, the Riccati iterations per
control step, and ``nav_table.py``'s figures on ``--conditions`` held-out conditions of
``spiral-path-nav`` (seed 1001) for the paper's gains with the whole feedforward and for each
``--tuned`` gains file.

    python benchmarks/solve_period.py --tuned robust=docs/tuned/spiral-path-nav-robust.yaml
    python benchmarks/solve_period.py --periods 0,0.02 --conditions 16 --json

Timings: the runs of every period are interleaved over ``--repeats`` rounds (one core) and
each period's minimum is kept: on a shared VM the minimum of interleaved runs is the figure
that compares.
"""

from __future__ import annotations

import os

# One core for BLAS/OpenMP, before numpy is imported anywhere.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.engine_speed import NAV_EFFECTS  # noqa: E402
from benchmarks.nav_table import _row  # noqa: E402
from sim_core import ScenarioError, get_scenario, simulate  # noqa: E402
from tuner.candidate import Candidate, load_candidate  # noqa: E402


def _periods(text: str) -> list[float]:
    """``--periods``: comma-separated seconds, each once (the loop's own check follows)."""
    try:
        out = [float(p) for p in text.split(",")]
    except ValueError:
        raise ValueError(f"--periods: comma-separated seconds, not {text!r}") from None
    if len(set(out)) != len(out):
        raise ValueError(f"--periods: each period once, not {text!r}")
    return out


def timings(periods: list[float], repeats: int) -> dict[float, dict[str, float]]:
    """Each period's nav-loop time over the ideal run's, and its iterations per step."""
    off = get_scenario("spiral-path")
    runs = {p: off.with_overrides(**NAV_EFFECTS, solve_period=p) for p in periods}
    for sc in (off, *runs.values()):
        simulate(sc)  # compiled and warm before any timing
    best = {p: float("inf") for p in (None, *periods)}
    iters: dict[float, float] = {}
    for _ in range(repeats):
        best[None] = min(best[None], simulate(off).elapsed_s)
        for p, sc in runs.items():
            res = simulate(sc)
            best[p] = min(best[p], res.elapsed_s)
            iters[p] = (res.engine_stats or {}).get("iterations", 0) / sc.n_steps
    return {
        p: {
            "s_per_run": best[p],
            "cost_ratio": best[p] / best[None],
            "iterations_per_step": iters[p],
            "ideal_s_per_run": best[None],
        }
        for p in periods
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--periods", default="0,0.02,0.05,0.1,0.2", help="seconds, comma-separated")
    ap.add_argument("--conditions", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tuned", action="append", default=[], metavar="LABEL=FILE.yaml")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    try:
        periods = _periods(args.periods)
        for p in periods:
            get_scenario("spiral-path-nav", solve_period=p)
        if args.conditions < 1 or args.repeats < 1:
            raise ValueError("--conditions and --repeats must be at least 1")
        sets: dict[str, Candidate] = {
            "paper + feedforward 1": Candidate(get_scenario("spiral-path-nav").paper_gains)
        }
        for item in args.tuned:
            label, sep, path = item.partition("=")
            if not sep or not label:
                raise ValueError(f"--tuned: LABEL=FILE.yaml, not {item!r}")
            sets[label] = load_candidate(path)
    except (ValueError, ScenarioError, OSError) as exc:
        ap.error(str(exc).splitlines()[0])
    out: dict[str, Any] = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "conditions": args.conditions,
        "periods": {},
    }
    times = timings(periods, args.repeats)
    for p in periods:
        rows = {}
        for label, cand in sets.items():
            print(f"period {p:g} s / {label} ...", file=sys.stderr)
            # The paper's gains fly the whole feedforward; a tuned set its own command group.
            over = {"solve_period": p}
            if label == "paper + feedforward 1":
                over["feedforward"] = 1.0
            rows[label] = _row("spiral-path-nav", over, {}, cand, args.conditions)
        out["periods"][f"{p:g}"] = {**times[p], "sets": rows}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        "| solve period | cost ratio | iterations/step | gains | position p99, m | yaw p99, rad "
        "| command variation, kN/s | applied variation, kN/s | saturated steps |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, e in out["periods"].items():
        for label, r in e["sets"].items():
            print(
                f"| {key} s | {e['cost_ratio']:.2f} | {e['iterations_per_step']:.2f} | {label} "
                f"| {r['position_p99']:.4f} | {r['yaw_p99']:.4f} "
                f"| {r['variation_median'] / 1e3:.2f} | {r['applied_variation_median'] / 1e3:.2f} "
                f"| {r['saturated_median']:.1%} |"
            )


if __name__ == "__main__":
    main()
