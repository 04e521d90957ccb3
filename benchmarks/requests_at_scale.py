"""REST calls and the study page with a large study present, the workers busy meanwhile.

Starts ``sdre-tune serve`` (2 workers) on a fresh SQLite file (or ``--db``, an empty
database such as a PostgreSQL one), runs a 12-trial study for real,
grows it by ``--trials`` finished trials in bulk (``tests/bulk.py``: minutes instead of the
hours the queue would take), queues a second study that keeps both workers busy, then runs
``benchmarks/load.py``'s 50 pollers over the requests of ``benchmarks/study_scale.py`` for
15 s and opens the study page in Chromium. Prints one JSON object.

Before the load, with the workers idle, each request is timed ``--sequential`` times one at a
time (``unloaded``: p50 and the API process's CPU time per request): what each request
costs the server when it has a core to itself, the figure to compare with the loaded ones.

    python -m benchmarks.requests_at_scale --trials 100000
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.load import poll
from benchmarks.study_scale import REQUESTS, cpu_seconds, page_seconds
from sdre_tune.local import start_service
from tests.bulk import grow_study


def unloaded(base: str, paths: tuple[str, ...], sid: int, pid: int, n: int) -> dict[str, Any]:
    """Each path ``n`` times, one request at a time: p50 wall time and the mean CPU time of
    the API process (``pid``) per request, in ms."""
    out: dict[str, Any] = {}
    with httpx.Client(base_url=base, timeout=60) as http:
        for p in paths:
            path = p.format(id=sid)
            http.get(path).raise_for_status()  # warm: the first read fills caches
            wall = []
            c0 = cpu_seconds(pid)
            for _ in range(n):
                t0 = time.perf_counter()
                http.get(path).raise_for_status()
                wall.append(time.perf_counter() - t0)
            cpu = (cpu_seconds(pid) - c0) / n
            out[p] = {"p50_ms": 1e3 * float(np.median(wall)), "cpu_ms": 1e3 * cpu}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=100_000)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--sequential", type=int, default=20, help="requests per path, unloaded")
    ap.add_argument(
        "--db", default=None, help="an empty database to use (default: a fresh SQLite file)"
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    url = args.db or f"sqlite:///{tmp / 'r.db'}"
    srv = start_service(url, tmp, workers=2)
    try:
        body = {
            "name": "big",
            "scenarios": ["station"],
            "sampler": "random",
            "n_trials": 12,
            "seed": 0,
            "duration": 1.0,
            "pruner": "none",
        }
        sid = srv.post("/api/v1/studies", json=body).json()["id"]
        while srv.get(f"/api/v1/studies/{sid}").json()["state"] != "completed":
            time.sleep(0.5)
        t0 = time.time()
        grow_study(url, sid, args.trials)
        grown = time.time() - t0
        n = srv.get(f"/api/v1/studies/{sid}").json()["n_done"]
        alone = unloaded(srv.url, _paths(n), sid, srv.proc.pid, args.sequential)
        busy = {**body, "name": "busy", "n_trials": 100_000, "seed": 1}
        srv.post("/api/v1/studies", json=busy)
        time.sleep(5)
        n = srv.get(f"/api/v1/studies/{sid}").json()["n_done"]
        out = asyncio.run(poll(srv.url, sid, args.clients, args.seconds, 0.5, _paths(n)))
        out.update(page_s=page_seconds(srv.url, sid), finished=n, grown_s=grown, unloaded=alone)
        print(json.dumps(out))
    finally:
        srv.stop(60)


def _paths(n: int) -> tuple[str, ...]:
    """``REQUESTS`` for a study of ``n`` finished trials: the poll since 20 trials ago, the
    last page, the last trial."""
    return tuple(
        p.replace("{seq}", str(n - 20))
        .replace("{offset}", str(n - 100))
        .replace("{last}", str(n - 1))
        for p in REQUESTS
    )


if __name__ == "__main__":
    main()
