"""A nominal and a robust study through the service, then the three certifications.

Starts ``sdre-tune serve`` (2 workers, a fresh SQLite file) unless ``--url`` names a running
service, queues a nominal study (one condition: the scenario as it is) and a robust one
(K conditions, CVaR, Wilcoxon pruning) with the same sampler, seed, objective and budget,
waits for both, and certifies the paper's gains, the nominal study's best and the robust
study's best on the same held-out conditions (seed 1001, drawn apart from the studies').
Prints how long each study took and where its workers' time went (trials and their summed
durations by ending: complete, pruned, failed, with the failures' reasons), the
certifications side by side, and the checks of the robust-tuning issue (``--json``: one
object).

    python benchmarks/robust_study.py                               # 300 trials, K = 16
    python benchmarks/robust_study.py --trials 40 --k 4 --certify 50 # a quick look
    python benchmarks/robust_study.py --url http://127.0.0.1:8765 --reuse  # studies exist
    python benchmarks/robust_study.py --compare-pruning  # and the robust study unpruned
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from sdre_tune.local import start_service
from sim_core import Gains, get_scenario
from tuner.candidate import Candidate
from tuner.certify import certify


def _wait(base: str, sid: int) -> dict[str, Any]:
    while True:
        s: dict[str, Any] = httpx.get(f"{base}/api/v1/studies/{sid}", timeout=30).json()
        if s["state"] in ("completed", "failed", "cancelled"):
            return s
        time.sleep(2.0)


def _study(base: str, body: dict[str, Any], reuse: bool) -> dict[str, Any]:
    if reuse:
        items = httpx.get(f"{base}/api/v1/studies?limit=500", timeout=30).json()["items"]
        found = [s for s in items if s["name"] == body["name"]]
        if found:
            return _wait(base, found[0]["id"])
    r = httpx.post(f"{base}/api/v1/studies", json=body, timeout=60)
    r.raise_for_status()
    return _wait(base, r.json()["id"])


def _trials(base: str, sid: int) -> dict[str, Any]:
    """What the study's trials flew and where its workers' time went: condition runs (whole
    horizons; pruned and failed trials too), and per kind of ending (complete, pruned,
    failed: a candidate scored with ``failure_value`` is failed) the trials, their summed
    duration and, for the failed, the reasons (first words) by count."""
    runs, offset = 0.0, 0
    kinds: dict[str, dict[str, Any]] = {
        k: {"n": 0, "seconds": 0.0} for k in ("complete", "pruned", "failed")
    }
    reasons: dict[str, int] = {}
    while True:
        page = httpx.get(
            f"{base}/api/v1/studies/{sid}/trials?offset={offset}&limit=500", timeout=60
        ).json()
        for t in page["items"]:
            runs += t.get("condition_runs") or 0.0
            kind = "failed" if t.get("failure") or t["state"] == "fail" else t["state"]
            if kind in kinds:
                kinds[kind]["n"] += 1
                kinds[kind]["seconds"] += t.get("duration_s") or 0.0
            if kind == "failed":
                why = " ".join(str(t.get("failure") or t["state"]).split()[:6])
                reasons[why] = reasons.get(why, 0) + 1
        offset += len(page["items"])
        if not page["items"] or offset >= page["total"]:
            kinds["failed"]["reasons"] = dict(sorted(reasons.items(), key=lambda kv: -kv[1]))
            return {"condition_runs": runs, "by_kind": kinds}


def _best(base: str, sid: int) -> Gains:
    b = httpx.get(f"{base}/api/v1/studies/{sid}/best", timeout=60).json()
    return Gains(tuple(b["Q"]), tuple(b["R"]))


def run(args: argparse.Namespace, base: str) -> dict[str, Any]:
    """Both studies, then the certifications; returns the figures."""
    objective: dict[str, Any] = {"weights": {"variation": args.variation_weight}}
    if args.failure_value is not None:
        objective["failure_value"] = args.failure_value
    common = {
        "scenarios": [args.scenario],
        "sampler": args.sampler,
        "n_trials": args.trials,
        "seed": args.seed,
        "objective": objective,
    }
    nominal = {"name": f"nominal-{args.sampler}", **common, "pruner": "median"}
    robust = {
        "name": f"robust-{args.sampler}",
        **common,
        "pruner": args.pruner,
        "conditions": {"k": args.k, "aggregate": "cvar", "alpha": 0.2},
    }
    studies = [("nominal", nominal), ("robust", robust)]
    if args.compare_pruning:
        # What the pruner saves and costs: the same robust study without it.
        studies.append(
            ("robust-unpruned", robust | {"name": robust["name"] + "-unpruned", "pruner": "none"})
        )
    out: dict[str, Any] = {"studies": {}}
    gains: dict[str, Gains | Candidate] = {"paper": get_scenario(args.scenario).paper_gains}
    for label, body in studies:
        print(f"{label} study ...", file=sys.stderr)
        s = _study(base, body, args.reuse)
        out["studies"][label] = {
            k: s[k]
            for k in ("name", "state", "n_done", "n_complete", "n_pruned", "n_failed", "elapsed_s")
        } | {
            "best_value": s["best_value"],
            "paper_value": s["paper_value"],
        }
        tr = _trials(base, s["id"])
        out["studies"][label]["condition_runs"] = (
            tr["condition_runs"] if "conditions" in body else None
        )
        out["studies"][label]["trial_seconds"] = tr["by_kind"]
        gains[f"{label}-tuned"] = _best(base, s["id"])
    print(f"certifying on {args.certify} held-out conditions ...", file=sys.stderr)
    cert = certify(
        gains,
        get_scenario(args.scenario),
        n=args.certify,
        seed=1001,
        spec={"position": args.position_limit, "yaw": args.yaw_limit},
        processes=args.jobs,
    ).to_json()
    out["certification"] = cert
    g = cert["gains"]

    def m(label: str, metric: str, q: str) -> float:
        return float(g[label]["metrics"][metric][q])

    out["checks"] = {
        "robust_p99_position_over_paper": m("robust-tuned", "position", "p99")
        / m("paper", "position", "p99"),
        "robust_p99_yaw_over_paper": m("robust-tuned", "yaw", "p99") / m("paper", "yaw", "p99"),
        "robust_median_variation_over_paper": m("robust-tuned", "variation", "median")
        / m("paper", "variation", "median"),
        "robust_beats_nominal_p99_position": m("robust-tuned", "position", "p99")
        < m("nominal-tuned", "position", "p99"),
        "robust_beats_nominal_median_variation": m("robust-tuned", "variation", "median")
        < m("nominal-tuned", "variation", "median"),
    }
    if "robust-unpruned" in out["studies"]:
        pr, un = out["studies"]["robust"], out["studies"]["robust-unpruned"]
        out["checks"] |= {
            "pruning_saves_condition_runs": 1.0 - pr["condition_runs"] / un["condition_runs"],
            "pruning_saves_wall_time": 1.0 - pr["elapsed_s"] / un["elapsed_s"],
            "pruned_best_value_over_unpruned": pr["best_value"] / un["best_value"],
            "pruned_p99_position_over_unpruned": m("robust-tuned", "position", "p99")
            / m("robust-unpruned-tuned", "position", "p99"),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default=None, help="a running service (default: start one)")
    ap.add_argument("--reuse", action="store_true", help="wait for studies of the same name")
    ap.add_argument("--scenario", default="spiral-path-real")
    ap.add_argument("--sampler", default="hill")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--k", type=int, default=16)
    ap.add_argument("--pruner", default="wilcoxon", help="of the robust study")
    ap.add_argument("--variation-weight", type=float, default=0.5)
    ap.add_argument(
        "--failure-value", type=float, default=None, help="score of a diverging candidate"
    )
    ap.add_argument("--certify", type=int, default=300, help="held-out conditions")
    ap.add_argument("--position-limit", type=float, default=0.05)
    ap.add_argument("--yaw-limit", type=float, default=0.05)
    ap.add_argument("--jobs", type=int, default=2, help="processes of the certification")
    ap.add_argument(
        "--compare-pruning",
        action="store_true",
        help="also run the robust study without pruning (what the pruner saves and costs)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.url:
        out = run(args, args.url.rstrip("/"))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            server = start_service(f"sqlite:///{Path(tmp) / 'robust.db'}", Path(tmp), workers=2)
            try:
                out = run(args, server.url)
            finally:
                server.stop(60)
    out["machine"] = {
        "cpu": platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for label, s in out["studies"].items():
        print(
            f"{label}: {s['name']} {s['state']} in {s['elapsed_s']:.0f} s: {s['n_done']} trials "
            f"({s['n_complete']} complete, {s['n_pruned']} pruned, {s['n_failed']} failed); "
            f"best {s['best_value']:.4g}, paper {s['paper_value']:.4g}"
            + (
                f"; {s['condition_runs']:.0f} condition runs flown"
                if s["condition_runs"] is not None
                else ""
            )
        )
        by = s["trial_seconds"]
        print(
            "  worker time by ending: "
            + ", ".join(f"{k} {v['n']} trials {v['seconds']:.0f} s" for k, v in by.items())
            + "".join(f"\n    failed: {n} x {why}" for why, n in by["failed"]["reasons"].items())
        )
    from sdre_tune.reports import certification_text

    print(certification_text(out["certification"]))
    for k, v in out["checks"].items():
        print(f"{k}: {v if isinstance(v, bool) else format(v, '.3f')}")


if __name__ == "__main__":
    main()
