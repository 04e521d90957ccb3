"""The service's own cost per trial: one worker, in process, on a SQLite file.

Queues a ``random``-sampler study on ``station`` cut to 1 s (a closed loop of a few ms),
runs it with one ``api.worker.Worker`` through the real queue, and times every trial (claim,
ask, evaluate, tell, count). The overhead is the median over trials of a trial's time minus
the time of its own closed-loop run (``simulate``, timed around the call in that trial),
over a window of trials early in the study and at its end. It
runs twice: with Optuna's plain ``RDBStorage`` (every parameter and attribute its own
transaction) and with ``tuner.optuna_adapter.batched.BatchedRDBStorage`` (the default).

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
from tuner import objective as objective_module  # noqa: E402
from tuner.optuna_adapter import backend_of  # noqa: E402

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


def _timed(
    db: str, n: int, batched: bool = True
) -> tuple[list[float], list[tuple[float, float]], float]:
    """Run ``n`` trials with one in-process worker: the times between trials' ends, the time
    each of those trials spent in its closed-loop runs (``simulate``, timed around the call,
    and the engine's own ``elapsed_s`` within it), and the wall time (which includes the
    worker's first read of the study).

    Why each trial's own closed loop: this machine's speed drifts by a third over minutes,
    and a closed loop timed apart from the trials then misstates the overhead by as much."""
    marks: list[float] = []
    loops: list[tuple[float, float]] = []
    in_loop = [0.0, 0.0]  # this trial's simulate() calls, and its engine's own elapsed_s
    real = getattr(objective_module, "simulate")  # noqa: B009 - a name it imports, replaced here

    def timed_simulate(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            res = real(*args, **kwargs)
            in_loop[1] += res.elapsed_s
            return res
        finally:
            in_loop[0] += time.perf_counter() - t0

    class Timed(Worker):
        def _run_claim(self, c: Claim) -> None:
            in_loop[:] = [0.0, 0.0]
            super()._run_claim(c)
            marks.append(time.perf_counter())
            loops.append((in_loop[0], in_loop[1]))

    w = Timed(db, poll=0.01, batched=batched)
    setattr(objective_module, "simulate", timed_simulate)  # noqa: B010
    try:
        t0 = time.perf_counter()
        w.run(max_trials=n)
        total = time.perf_counter() - t0
    finally:
        setattr(objective_module, "simulate", real)  # noqa: B010
    w.db.dispose()
    backend_of(w.storage).engine.dispose()
    # The time between the ends of trials k-1 and k holds trial k's closed loop.
    return [b - a for a, b in itertools.pairwise(marks)], loops[1:], total


def _run(batched: bool, n: int, window: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        db = f"sqlite:///{Path(d) / 'o.db'}"
        _queue(db, n)
        dt, loops, total = _timed(db, n, batched)
        size = (Path(d) / "o.db").stat().st_size
    over = [a - b for a, (b, _) in zip(dt, loops, strict=True)]
    early = slice(window // 2, window // 2 + window)
    return {
        "trials": n,
        "wall_s": total,
        "early_ms_per_trial": 1e3 * statistics.median(dt[early]),
        "late_ms_per_trial": 1e3 * statistics.median(dt[-window:]),
        "early_overhead_ms": 1e3 * statistics.median(over[early]),
        "late_overhead_ms": 1e3 * statistics.median(over[-window:]),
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
            dt, loops, total = _timed(db, n)
            have += n
            out.append(
                {
                    "finished_before": size,
                    "trials": n,
                    "wall_s": total,
                    # The first 10 include the worker's first read of the study.
                    "ms_per_trial": 1e3 * statistics.median(dt[10:]),
                    # The trial's simulate() calls, and the engine's time within them
                    # (the rest: building the reference and assembling the result).
                    "closed_loop_ms": 1e3 * statistics.median(b for b, _ in loops[10:]),
                    "engine_ms": 1e3 * statistics.median(e for _, e in loops[10:]),
                    "overhead_ms": 1e3
                    * statistics.median(
                        a - b for a, (b, _) in zip(dt[10:], loops[10:], strict=True)
                    ),
                    "overhead_beyond_engine_ms": 1e3
                    * statistics.median(
                        a - e for a, (_, e) in zip(dt[10:], loops[10:], strict=True)
                    ),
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
        after = 1e3 * statistics.median(simulate(sc).elapsed_s for _ in range(30))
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
        print(
            "| finished trials before | ms per trial (median) | its simulate() (engine) | "
            "overhead (beyond the engine) | wall s |"
        )
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            print(
                f"| {r['finished_before']:,} | {r['ms_per_trial']:.1f} | "
                f"{r['closed_loop_ms']:.1f} ({r['engine_ms']:.1f}) | {r['overhead_ms']:.1f} "
                f"({r['overhead_beyond_engine_ms']:.1f}) | {r['wall_s']:.0f} |"
            )
        return
    for label, batched in (("plain", False), ("batched", True)):
        out["modes"][label] = _run(batched, args.trials, args.window)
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
