"""The service's own cost per trial: one worker, in process, on a SQLite file.

Queues a ``random``-sampler study on ``station`` cut to 1 s (a closed loop of a few ms),
runs it with one ``api.worker.Worker`` through the real queue, and times every trial (claim,
ask, evaluate, tell, count). The overhead is a trial's median time minus the median time of
the closed-loop run itself, over a window of trials early in the study and at its end. It
runs twice: with Optuna's plain ``RDBStorage`` (every parameter and attribute its own
transaction) and with ``tuner.batched.BatchedRDBStorage`` (the default).

With ``--at``, the same worker's cost as the study grows (batched storage only): a 12-trial
study run for real, grown in bulk (``tests/bulk.py``) to each size in turn, and at each size
``--trials`` more trials run through the queue, timed as above. ``--db`` puts that study in
an empty database of the user's (PostgreSQL); the default is a fresh SQLite file.

    python -m benchmarks.trial_overhead                 # 1,000 trials per mode, a table
    python -m benchmarks.trial_overhead --trials 3000 --json
    python -m benchmarks.trial_overhead --at 1000,10000,100000 --trials 200 --json
    python -m benchmarks.trial_overhead --at 1000,10000 --db postgresql://user@host/empty
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import optuna  # noqa: E402
import sqlalchemy as sa  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from api.app import create_app  # noqa: E402
from api.db import StudyRow, make_engine  # noqa: E402
from api.queue import Claim  # noqa: E402
from api.settings import Settings  # noqa: E402
from api.worker import Worker  # noqa: E402
from sim_core import get_scenario, simulate  # noqa: E402
from tests.bulk import grow_study  # noqa: E402

optuna.logging.set_verbosity(optuna.logging.ERROR)


def _queue(db: str, n: int, pruner: str | None = None) -> int:
    """Queue the benchmark's study of ``n`` trials on ``db``; returns its id."""
    body: dict[str, Any] = {
        "name": "overhead",
        "scenarios": ["station"],
        "sampler": "random",
        "n_trials": n,
        "seed": 0,
        "duration": 1.0,
    }
    if pruner is not None:
        body["pruner"] = pruner
    with TestClient(create_app(Settings(db_url=db), dashboard=False)) as c:
        r = c.post("/api/v1/studies", json=body)
        assert r.status_code == 201, r.text
        return int(r.json()["id"])


def _timed(db: str, n: int, batched: bool = True) -> tuple[list[float], float]:
    """Run ``n`` trials with one in-process worker: the times between trials' ends, and the
    wall time (which includes the worker's first read of the study)."""
    marks: list[float] = []

    class Timed(Worker):
        def _run_claim(self, c: Claim) -> None:
            super()._run_claim(c)
            marks.append(time.perf_counter())

    w = Timed(db, poll=0.01, batched=batched)
    t0 = time.perf_counter()
    w.run(max_trials=n)
    total = time.perf_counter() - t0
    w.db.dispose()
    w.storage.engine.dispose()
    return [b - a for a, b in itertools.pairwise(marks)], total


def _run(batched: bool, n: int, window: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        db = f"sqlite:///{Path(d) / 'o.db'}"
        _queue(db, n)
        dt, total = _timed(db, n, batched)
        size = (Path(d) / "o.db").stat().st_size
    return {
        "trials": n,
        "wall_s": total,
        "early_ms_per_trial": 1e3 * statistics.median(dt[window // 2 : window // 2 + window]),
        "late_ms_per_trial": 1e3 * statistics.median(dt[-window:]),
        "db_mb": size / 2**20,
    }


def _at_scale(sizes: list[int], n: int, url: str | None) -> list[dict[str, Any]]:
    """The batched worker's time per trial after the study is grown to each of ``sizes``."""
    out = []
    with tempfile.TemporaryDirectory() as d:
        db = url or f"sqlite:///{Path(d) / 'scale.db'}"
        sid = _queue(db, 12, pruner="none")
        Worker(db, poll=0.01).run(exit_when_idle=True)
        have = 12
        for size in sizes:
            if size > have:
                grow_study(db, sid, size - have)
                have = size
            engine = make_engine(db)
            with engine.begin() as c:
                # More trials for the study the worker is about to run.
                c.execute(
                    sa.update(StudyRow)
                    .where(StudyRow.id == sid)
                    .values(n_trials=StudyRow.n_trials + n, state="running")
                )
            engine.dispose()
            dt, total = _timed(db, n)
            have += n
            out.append(
                {
                    "finished_before": size,
                    "trials": n,
                    "wall_s": total,
                    # The first 10 include the worker's first read of the study.
                    "ms_per_trial": 1e3 * statistics.median(dt[10:]),
                }
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--at", default=None, help="study sizes, comma-separated: the growth mode (batched)"
    )
    ap.add_argument("--db", default=None, help="an empty database for --at (default: SQLite)")
    args = ap.parse_args()
    # Bad arguments are refused before any work (the closed loop is timed first).
    if args.db is not None and args.at is None:
        ap.error("--db is for --at (the comparison of storages runs on SQLite files)")
    if args.trials < 20:
        ap.error("--trials must be at least 20 (the first 10 are not timed)")
    sizes: list[int] = []
    if args.at is not None:
        try:
            sizes = sorted(int(x) for x in args.at.split(","))
        except ValueError:
            ap.error(f"--at takes study sizes separated by commas, not {args.at!r}")
        if not sizes or sizes[0] < 12:
            ap.error("--at: each size must be at least 12 (the study's real trials)")
    sc = get_scenario("station", duration=1.0)
    simulate(sc)
    loop_ms = 1e3 * statistics.median(simulate(sc).elapsed_s for _ in range(30))
    out: dict[str, Any] = {"closed_loop_ms": loop_ms, "modes": {}}
    if args.at is not None:
        rows = _at_scale(sizes, args.trials, args.db)
        # The closed loop again, after: this machine's speed drifts over minutes.
        after = 1e3 * statistics.median(simulate(sc).elapsed_s for _ in range(30))
        for r in rows:
            r["overhead_ms"] = r["ms_per_trial"] - (loop_ms + after) / 2
        scale = {
            "closed_loop_ms": [loop_ms, after],
            "database": "postgresql" if args.db else "sqlite",
            "at": rows,
            "machine": {"cpu": platform.machine(), "python": platform.python_version()},
        }
        if args.json:
            print(json.dumps(scale, indent=2))
            return
        print(f"closed loop of one trial: {loop_ms:.1f} ms before, {after:.1f} ms after")
        print("| finished trials before | ms per trial (median) | overhead | wall s |")
        print("| --- | --- | --- | --- |")
        for r in rows:
            print(
                f"| {r['finished_before']:,} | {r['ms_per_trial']:.1f} | "
                f"{r['overhead_ms']:.1f} | {r['wall_s']:.0f} |"
            )
        return
    for label, batched in (("plain", False), ("batched", True)):
        m = _run(batched, args.trials, args.window)
        m["early_overhead_ms"] = m["early_ms_per_trial"] - loop_ms
        m["late_overhead_ms"] = m["late_ms_per_trial"] - loop_ms
        out["modes"][label] = m
    out["machine"] = {"cpu": platform.machine(), "python": platform.python_version()}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    w = args.window
    print(f"closed loop of one trial: {loop_ms:.1f} ms")
    print(
        f"| storage | ms per trial, trials {w // 2}-{w // 2 + w} | overhead | "
        f"ms per trial, last {w} of {args.trials} | overhead | wall s |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for label, m in out["modes"].items():
        print(
            f"| {label} | {m['early_ms_per_trial']:.1f} | {m['early_overhead_ms']:.1f} | "
            f"{m['late_ms_per_trial']:.1f} | {m['late_overhead_ms']:.1f} | {m['wall_s']:.0f} |"
        )


if __name__ == "__main__":
    main()
