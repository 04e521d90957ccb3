"""REST calls and the study page with a large study present, the workers busy meanwhile.

Starts ``sdre-tune serve`` (2 workers) on a fresh SQLite file, runs a 12-trial study for real,
grows it by ``--trials`` finished trials in bulk (``tests/bulk.py``: minutes instead of the
hours the queue would take), queues a second study that keeps both workers busy, then runs
``benchmarks/load.py``'s 50 pollers over the requests of ``benchmarks/study_scale.py`` for
15 s and opens the study page in Chromium. Prints one JSON object.

    python -m benchmarks.requests_at_scale --trials 100000
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import time
from pathlib import Path

from benchmarks.load import poll
from benchmarks.study_scale import REQUESTS, page_seconds
from sdre_tune.local import start_service
from tests.bulk import grow_study


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=100_000)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=15.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    url = f"sqlite:///{tmp / 'r.db'}"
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
        busy = {**body, "name": "busy", "n_trials": 100_000, "seed": 1}
        srv.post("/api/v1/studies", json=busy)
        time.sleep(5)
        n = srv.get(f"/api/v1/studies/{sid}").json()["n_done"]
        paths = tuple(
            p.replace("{seq}", str(n - 20))
            .replace("{offset}", str(n - 100))
            .replace("{last}", str(n - 1))
            for p in REQUESTS
        )
        out = asyncio.run(poll(srv.url, sid, args.clients, args.seconds, 0.5, paths))
        out.update(page_s=page_seconds(srv.url, sid), finished=n, grown_s=grown)
        print(json.dumps(out))
    finally:
        srv.stop(60)


if __name__ == "__main__":
    main()
