"""Heavy requests against a running service: do the light ones stay fast, is the surplus
told 429, does every accepted job finish?

Starts ``sdre-tune serve --workers 2`` on a fresh SQLite file with the job bound at
``--max-jobs`` (default 8), runs a small study on ``spiral-path-real`` (20 s) to have a trial
to certify, then sends ``--heavy`` (default 16) requests at once from as many threads: half
``POST /simulate`` of the reference engine on the 60 s spiral (about 14 s of a core each),
half ``POST .../certify`` of 200 conditions. Meanwhile one client polls ``GET /healthz``
and the study's ``GET /summary`` in turn every 50 ms, until every accepted job has ended.
Prints the answers' status codes, the polled latencies (p50, p99, max) and each job's end.

    python benchmarks/jobs_load.py --json > docs/results/jobs/load-bound-8.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

# Run as ``python benchmarks/jobs_load.py`` from the checkout: its root holds ``benchmarks``.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdre_tune.local import start_service

V1 = "/api/v1"


def _wait_study(base: str, sid: int, timeout: float = 600) -> None:
    deadline = time.monotonic() + timeout
    while httpx.get(f"{base}{V1}/studies/{sid}", timeout=30).json()["state"] != "completed":
        if time.monotonic() > deadline:
            raise RuntimeError("the study did not finish")
        time.sleep(0.5)


def run(base: str, heavy: int) -> dict[str, Any]:
    """The study, the burst, the polling, the jobs' ends."""
    study = {
        "name": "load",
        "scenarios": ["spiral-path-real"],
        "duration": 20.0,
        "n_trials": 4,
        "sampler": "random",
        "seed": 0,
    }
    sid = httpx.post(f"{base}{V1}/studies", json=study, timeout=30).json()["id"]
    _wait_study(base, sid)
    trial = httpx.get(f"{base}{V1}/studies/{sid}/best", timeout=30).json()["trial"]
    requests = [
        ("POST", f"{V1}/simulate", {"scenario": "spiral", "engine": "reference"})
        if i % 2 == 0
        else (
            "POST",
            f"{V1}/studies/{sid}/trials/{trial}/certify",
            {"conditions": 200, "seed": 100 + i},
        )
        for i in range(heavy)
    ]
    answers: list[dict[str, Any]] = [{} for _ in requests]
    start = threading.Barrier(len(requests) + 1)

    def send(i: int) -> None:
        method, path, body = requests[i]
        start.wait()
        t0 = time.perf_counter()
        r = httpx.request(method, f"{base}{path}", json=body, timeout=60)
        answers[i] = {
            "path": path,
            "status": r.status_code,
            "seconds": time.perf_counter() - t0,
            "retry_after": r.headers.get("retry-after"),
            "job": r.json().get("url") if r.status_code == 202 else None,
        }

    threads = [threading.Thread(target=send, args=(i,)) for i in range(len(requests))]
    for t in threads:
        t.start()
    polled: dict[str, list[float]] = {"healthz": [], "summary": []}
    stop = threading.Event()

    def poll() -> None:
        with httpx.Client(base_url=base, timeout=30) as c:
            while not stop.is_set():
                for key, path in (
                    ("healthz", "/healthz"),
                    ("summary", f"{V1}/studies/{sid}/summary"),
                ):
                    t0 = time.perf_counter()
                    c.get(path).raise_for_status()
                    polled[key].append(1e3 * (time.perf_counter() - t0))
                    stop.wait(0.05)

    poller = threading.Thread(target=poll)
    poller.start()
    t_burst = time.perf_counter()
    start.wait()
    for t in threads:
        t.join()
    jobs = [a["job"] for a in answers if a["job"]]
    ends: list[dict[str, Any]] = []
    deadline = time.monotonic() + 1800
    pending = list(jobs)
    while pending and time.monotonic() < deadline:
        time.sleep(1.0)
        for url in list(pending):
            j = httpx.get(f"{base}{url}", timeout=30).json()
            if j["state"] not in ("queued", "running"):
                pending.remove(url)
                ends.append(
                    {
                        "job": j["id"],
                        "kind": j["kind"],
                        "state": j["state"],
                        "has_result": j["result"] is not None,
                        "seconds_after_burst": time.perf_counter() - t_burst,
                    }
                )
    stop.set()
    poller.join()

    def pct(v: list[float]) -> dict[str, float]:
        a = np.array(v)
        return {
            "n": int(a.size),
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
        }

    statuses: dict[str, int] = {}
    for a in answers:
        statuses[str(a["status"])] = statuses.get(str(a["status"]), 0) + 1
    return {
        "heavy_requests": heavy,
        "statuses": statuses,
        "answer_seconds_max": max(a["seconds"] for a in answers),
        "latency_ms": {k: pct(v) for k, v in polled.items()},
        "jobs": ends,
        "all_accepted_completed": len(ends) == len(jobs)
        and all(e["state"] == "completed" and e["has_result"] for e in ends),
        "seconds": time.perf_counter() - t_burst,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--heavy", type=int, default=16)
    ap.add_argument("--max-jobs", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = {
            "SDRE_TUNE_MAX_JOBS": str(args.max_jobs),
            "SDRE_TUNE_MAX_JOBS_PER_TOKEN": str(args.max_jobs),
        }
        server = start_service(f"sqlite:///{tmp}/load.db", Path(tmp), workers=2, env=env)
        try:
            out = run(server.url, args.heavy)
        finally:
            server.stop()
    out["machine"] = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    out["args"] = vars(args)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"{args.heavy} heavy requests at once: answers {out['statuses']} "
        f"(slowest answer {out['answer_seconds_max']:.2f} s)"
    )
    for k, v in out["latency_ms"].items():
        print(
            f"  GET {k}: {v['n']} polls, p50 {v['p50']:.1f} ms, p99 {v['p99']:.1f} ms, "
            f"max {v['max']:.1f} ms"
        )
    print(
        f"  accepted jobs: {len(out['jobs'])}, all completed with a result: "
        f"{out['all_accepted_completed']}"
    )
    print(f"  done {out['seconds']:.0f} s after the burst")


if __name__ == "__main__":
    main()
