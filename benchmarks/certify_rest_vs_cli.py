"""A certification through the service against the same one on the command line.

Certifies ``--gains`` beside the scenario's baseline on ``--conditions`` held-out conditions
(seed ``--seed``) twice: ``sdre-tune certify --jobs 2`` (two processes here) and ``sdre-tune
certify --server URL`` (a job of a fresh ``serve --workers 2``, in chunks of 64 conditions),
one after the other on the same machine. Prints both wall times and the largest relative
difference of any reported figure (median, p90, p99, worst of every metric, for both gain
sets), which should be 0: the chunks are whole lane groups of the same draw.

    python benchmarks/certify_rest_vs_cli.py --json > docs/results/jobs/certify-rest-vs-cli.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# Run as ``python benchmarks/certify_rest_vs_cli.py`` from the checkout.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdre_tune.local import sdre_tune_command, start_service

ROOT = Path(__file__).resolve().parents[1]


def _certify(args: list[str]) -> tuple[dict[str, Any], float]:
    t0 = time.perf_counter()
    p = subprocess.run(
        [*sdre_tune_command(), "certify", *args, "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    took = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(p.stderr.strip())
    report: dict[str, Any] = json.loads(p.stdout)
    return report, took


def largest_difference(a: dict[str, Any], b: dict[str, Any]) -> float:
    """The largest relative difference of the figures of two reports, gain set by position."""
    worst = 0.0
    for ga, gb in zip(a["gains"].values(), b["gains"].values(), strict=True):
        if ga["diverged"] != gb["diverged"]:
            return float("inf")
        for m, qs in ga["metrics"].items():
            for q, va in qs.items():
                vb = gb["metrics"][m][q]
                if va is None or vb is None:
                    if va is not vb:
                        return float("inf")
                    continue
                worst = max(worst, abs(va - vb) / max(1.0, abs(va)))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gains", default=str(ROOT / "docs/tuned/spiral-path-nav-robust.yaml"))
    ap.add_argument("--scenario", default="spiral-path-nav")
    ap.add_argument("--conditions", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1001)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    common = [
        args.gains,
        "--scenario",
        args.scenario,
        "--conditions",
        str(args.conditions),
        "--seed",
        str(args.seed),
    ]
    cli, cli_s = _certify([*common, "--jobs", "2"])
    with tempfile.TemporaryDirectory() as tmp:
        server = start_service(f"sqlite:///{tmp}/cert.db", Path(tmp), workers=2)
        try:
            rest, rest_s = _certify([*common, "--server", server.url])
        finally:
            server.stop()
    out = {
        "conditions": args.conditions,
        "scenario": args.scenario,
        "cli_jobs_2_seconds": cli_s,
        "rest_2_workers_seconds": rest_s,
        "largest_relative_difference": largest_difference(cli, rest),
        "cli": cli,
        "rest": rest,
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
        },
        "args": vars(args),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    diff = out["largest_relative_difference"]
    print(
        f"{args.conditions} conditions of {args.scenario}: CLI --jobs 2 {cli_s:.0f} s, "
        f"REST on 2 workers {rest_s:.0f} s; largest difference {diff:.2e}"
    )


if __name__ == "__main__":
    main()
