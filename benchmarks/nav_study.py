"""The controller a real vehicle runs, tuned robustly: Q, R, the filter and the command together.

Starts ``sdre-tune serve`` (2 workers, a fresh SQLite file) unless ``--url`` names one, runs
a robust study on ``--scenario`` (default ``spiral-path-nav``: K conditions, CVaR, Wilcoxon
pruning) tuning the gains with the ``filter`` and ``command`` parameter groups, then a
nominal study (one condition, median pruner) given as many trials as the robust study flew
condition runs (so both flew the same number of closed loops), and certifies on the same
held-out conditions (seed 1001): the paper's gains in the raw loop (``--raw-scenario``,
default the ``-real`` twin), the paper's gains in this loop (filter and command at their
defaults), the nominal and the robust study's best. Prints the checks of the issue that asked
for it, and exports the robust best as ``--export`` (YAML: Q, R, filter:, command:).

    python benchmarks/nav_study.py --json > docs/results/nav-study-spiral-path-nav/study.json
    python benchmarks/nav_study.py --trials 40 --k 4 --certify 50   # a quick look
    python benchmarks/nav_study.py --seeds 1,2,3 --json   # robust vs nominal, a pair per seed
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from pydantic import ValidationError

# Run as ``python benchmarks/nav_study.py`` from the checkout: its root holds ``benchmarks``.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.robust_study import _study, _trials
from sdre_tune.local import start_service
from sim_core import Gains, Scenario, ScenarioError, get_scenario
from tuner.candidate import Candidate, with_defaults
from tuner.certify import certify
from tuner.loop import LoopSpec

GROUPS = ["filter", "command"]
#: The command group with the lead at its default and the whole feedforward.
FEEDFORWARD = {"lead_time": 0.1, "feedforward": 1.0}


def _best(base: str, sid: int) -> Candidate:
    b = httpx.get(f"{base}/api/v1/studies/{sid}/best", timeout=60).json()
    return Candidate(Gains(tuple(b["Q"]), tuple(b["R"])), b.get("groups") or {})


def _summary(s: dict[str, Any], tr: dict[str, Any]) -> dict[str, Any]:
    keep = ("name", "state", "n_done", "n_complete", "n_pruned", "n_failed", "elapsed_s")
    return {k: s[k] for k in keep} | {
        "best_value": s["best_value"],
        "paper_value": s["paper_value"],
        "condition_runs": tr["condition_runs"],
        "trial_seconds": tr["by_kind"],
    }


def _scenario(args: argparse.Namespace) -> Scenario:
    """The studies' scenario with ``--loop``'s settings, as the service applies them."""
    loop = LoopSpec.model_validate(json.loads(args.loop))
    return get_scenario(args.scenario).with_overrides(**loop.overrides())


def _held_out(args: argparse.Namespace, sets: dict[str, Any], scenario: Scenario) -> Any:
    """Certify ``sets`` on the held-out conditions every figure here uses (seed 1001)."""
    spec = {"position": args.position_limit, "yaw": args.yaw_limit}
    return certify(
        sets, scenario, n=args.certify, seed=1001, spec=spec, processes=args.jobs
    ).to_json()


def _pair(
    args: argparse.Namespace, base: str, seed: int
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The robust study of ``seed`` and the nominal study given its condition runs: both
    studies as the service reports them, and their summaries."""
    objective: dict[str, Any] = {"weights": {"variation": args.variation_weight}}
    if args.failure_value is not None:
        objective["failure_value"] = args.failure_value
    common = {
        "scenarios": [args.scenario],
        "sampler": args.sampler,
        "seed": seed,
        "objective": objective,
        "groups": GROUPS,
        "space": json.loads(args.space),
    }
    loop = json.loads(args.loop)
    if loop:
        common["loop"] = loop
    # The seed (and a loop's settings) are in the names so that ``--reuse`` finds each
    # seed's own studies.
    tag = f"{args.sampler}" if seed == 0 else f"{args.sampler}-seed{seed}"
    if loop:
        tag += "-" + "-".join(f"{k}{v}" for k, v in sorted(loop.items()))
    robust = {
        "name": f"nav-robust-{tag}",
        **common,
        "n_trials": args.trials,
        "pruner": args.pruner,
        "conditions": {"k": args.k, "aggregate": "cvar", "alpha": 0.2},
    }
    summaries: dict[str, Any] = {}
    t0 = time.perf_counter()
    print(f"robust study (seed {seed}) ...", file=sys.stderr)
    s = _study(base, robust, args.reuse)
    tr = _trials(base, s["id"])
    summaries["robust"] = _summary(s, tr) | {"wall_s": time.perf_counter() - t0}
    runs = max(1, round(tr["condition_runs"]))
    nominal = {"name": f"nav-nominal-{tag}", **common, "n_trials": runs}
    nominal["pruner"] = "median"
    print(
        f"nominal study of {runs} trials (the robust study's condition runs) ...", file=sys.stderr
    )
    t1 = time.perf_counter()
    n = _study(base, nominal, args.reuse)
    summaries["nominal"] = _summary(n, _trials(base, n["id"])) | {
        "wall_s": time.perf_counter() - t1
    }
    return s, n, summaries


def run_seeds(args: argparse.Namespace, base: str, seeds: list[int]) -> dict[str, Any]:
    """Robust against nominal, one pair of studies per seed, both bests certified on the same
    held-out conditions: is the robust study's p99 position the lower, and by how much?

    With 2 workers one study's path varies from run to run, so a single pair cannot say
    which study is the better; several seeds can."""
    sc = _scenario(args)
    rows: list[dict[str, Any]] = []
    for seed in seeds:
        s, n, summaries = _pair(args, base, seed)
        t2 = time.perf_counter()
        cert = _held_out(
            args,
            {"nominal-tuned": _best(base, n["id"]), "robust-tuned": _best(base, s["id"])},
            sc,
        )
        row: dict[str, Any] = {"seed": seed, "studies": summaries}
        row["certification_s"] = time.perf_counter() - t2
        for label in ("nominal", "robust"):
            g = cert["gains"][f"{label}-tuned"]
            row[label] = {
                "p99_position": g["metrics"]["position"]["p99"],
                "p99_yaw": g["metrics"]["yaw"]["p99"],
                "median_variation": g["metrics"]["variation"]["median"],
                "median_applied_variation": g["metrics"]["applied_variation"]["median"],
                "diverged": g["diverged"],
            }
        row["robust_beats_nominal_p99_position"] = (
            row["robust"]["p99_position"] < row["nominal"]["p99_position"]
        )
        print(
            f"seed {seed}: p99 position robust {row['robust']['p99_position']:.4f} m, "
            f"nominal {row['nominal']['p99_position']:.4f} m",
            file=sys.stderr,
        )
        rows.append(row)
    diff = [r["robust"]["p99_position"] - r["nominal"]["p99_position"] for r in rows]
    return {
        "args": vars(args),
        "seeds": rows,
        "summary": {
            "pairs": len(rows),
            "robust_wins": sum(d < 0 for d in diff),
            "median_p99_position_robust": statistics.median(
                r["robust"]["p99_position"] for r in rows
            ),
            "median_p99_position_nominal": statistics.median(
                r["nominal"]["p99_position"] for r in rows
            ),
            "mean_difference_m": statistics.fmean(diff),
            "sd_difference_m": statistics.stdev(diff) if len(diff) > 1 else None,
        },
    }


def run(args: argparse.Namespace, base: str) -> dict[str, Any]:
    """Both studies, the certifications and the checks."""
    out: dict[str, Any] = {"args": vars(args)}
    s, n, out["studies"] = _pair(args, base, args.seed)
    if args.export:
        text = httpx.get(f"{base}/api/v1/studies/{s['id']}/export.yaml", timeout=60).text
        Path(args.export).parent.mkdir(parents=True, exist_ok=True)
        Path(args.export).write_text(text)
    # The studies' loop; the paper's raw loop (the targets' denominator) stays as it is.
    sc = _scenario(args)
    raw = get_scenario(args.raw_scenario or args.scenario.replace("-nav", "-real"))
    print(f"certifying on {args.certify} held-out conditions ...", file=sys.stderr)
    t2 = time.perf_counter()
    cert_raw = _held_out(args, {"paper-raw": raw.paper_gains}, raw)
    cert = _held_out(
        args,
        {
            "paper": with_defaults(sc.paper_gains, GROUPS),
            # The law alone: the paper's gains with the model's whole feedforward, untuned.
            "paper-feedforward": Candidate(
                sc.paper_gains,
                {**with_defaults(sc.paper_gains, GROUPS).groups, "command": FEEDFORWARD},
            ),
            "nominal-tuned": _best(base, n["id"]),
            "robust-tuned": _best(base, s["id"]),
        },
        sc,
    )
    out["certification_s"] = time.perf_counter() - t2
    out["certification_raw"] = cert_raw
    out["certification"] = cert
    g = {**cert["gains"], **cert_raw["gains"]}

    def m(label: str, metric: str, q: str) -> float:
        return float(g[label]["metrics"][metric][q])

    out["checks"] = {
        "robust_p99_position_over_paper_raw (<= 0.25)": m("robust-tuned", "position", "p99")
        / m("paper-raw", "position", "p99"),
        "robust_p99_position_over_paper_here (<= 0.3)": m("robust-tuned", "position", "p99")
        / m("paper", "position", "p99"),
        "robust_p99_yaw_over_paper_raw (<= 0.35)": m("robust-tuned", "yaw", "p99")
        / m("paper-raw", "yaw", "p99"),
        "robust_median_variation_over_paper_raw (<= 1)": m("robust-tuned", "variation", "median")
        / m("paper-raw", "variation", "median"),
        "robust_median_applied_variation_over_paper_raw (<= 1.5)": m(
            "robust-tuned", "applied_variation", "median"
        )
        / m("paper-raw", "applied_variation", "median"),
        "robust_beats_nominal_p99_position": m("robust-tuned", "position", "p99")
        < m("nominal-tuned", "position", "p99"),
        "paper_feedforward_p99_position_over_paper_raw": m("paper-feedforward", "position", "p99")
        / m("paper-raw", "position", "p99"),
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default=None, help="a running service (default: start one)")
    ap.add_argument("--reuse", action="store_true", help="wait for studies of the same name")
    ap.add_argument("--scenario", default="spiral-path-nav")
    ap.add_argument("--raw-scenario", default=None, help="the paper's loop (default: -real)")
    ap.add_argument("--sampler", default="tpe")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--seeds",
        default=None,
        help="comma-separated seeds: one robust/nominal pair each, only the tuned sets "
        "certified, a paired summary (instead of the single study's checks)",
    )
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--k", type=int, default=16)
    ap.add_argument("--pruner", default="wilcoxon", help="of the robust study")
    ap.add_argument("--space", default="{}", help="the search space, JSON (tuner.space)")
    ap.add_argument(
        "--loop",
        default="{}",
        help="both studies' and the certification's loop, JSON: {\"solve_period\": 0.02}",
    )
    ap.add_argument("--variation-weight", type=float, default=0.5)
    ap.add_argument("--failure-value", type=float, default=1000.0)
    ap.add_argument("--certify", type=int, default=1000, help="held-out conditions")
    ap.add_argument("--position-limit", type=float, default=0.05)
    ap.add_argument("--yaw-limit", type=float, default=0.05)
    ap.add_argument("--jobs", type=int, default=2, help="processes of the certification")
    ap.add_argument("--export", default=None, help="write the robust best here (YAML)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    seeds: list[int] | None = None
    if args.seeds:
        try:
            seeds = [int(x) for x in args.seeds.split(",")]
        except ValueError:
            ap.error(f"--seeds: comma-separated integers, not {args.seeds!r}")
        if len(set(seeds)) != len(seeds):
            ap.error(f"--seeds: each seed once, not {args.seeds!r}")
    try:
        if not isinstance(json.loads(args.loop), dict):
            raise ValueError("an object of loop settings")
        _scenario(args)
    except (ValueError, ScenarioError) as exc:
        if isinstance(exc, ValidationError):
            e = exc.errors()[0]
            why = f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
        else:
            why = str(exc)
        ap.error(f"--loop: {why.splitlines()[0]}")

    def go(base: str) -> dict[str, Any]:
        return run(args, base) if seeds is None else run_seeds(args, base, seeds)

    if args.url:
        out = go(args.url.rstrip("/"))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            server = start_service(f"sqlite:///{Path(tmp) / 'nav.db'}", Path(tmp), workers=2)
            try:
                out = go(server.url)
            finally:
                server.stop(60)
    out["machine"] = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    if seeds is not None:
        for r in out["seeds"]:
            print(
                f"seed {r['seed']}: p99 position robust {r['robust']['p99_position']:.4f} m, "
                f"nominal {r['nominal']['p99_position']:.4f} m; yaw robust "
                f"{r['robust']['p99_yaw']:.4f}, nominal {r['nominal']['p99_yaw']:.4f} rad"
            )
        print(json.dumps(out["summary"], indent=2))
        return
    for label, s in out["studies"].items():
        print(
            f"{label}: {s['name']} {s['state']} in {s['elapsed_s']:.0f} s: {s['n_done']} trials "
            f"({s['n_complete']} complete, {s['n_pruned']} pruned, {s['n_failed']} failed); "
            f"best {s['best_value']:.4g}, paper {s['paper_value']:.4g}; "
            f"{s['condition_runs']:.0f} condition runs"
        )
    from sdre_tune.reports import certification_text

    print(certification_text(out["certification_raw"]))
    print(certification_text(out["certification"]))
    for k, v in out["checks"].items():
        print(f"{k}: {v if isinstance(v, bool) else format(v, '.3f')}")


if __name__ == "__main__":
    main()
