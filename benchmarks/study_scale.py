"""A study of N trials through the real queue, measured as it grows.

Starts ``sdre-tune serve`` (the API and ``--workers`` worker processes) on a fresh database,
queues one ``random``-sampler study of N trials on ``station`` cut to ``--duration`` seconds
(a closed loop of a few ms, so the service's own cost shows), and at each checkpoint (a
number of finished trials) reports:

- trials/s through the queue since the last checkpoint, and the service's overhead per trial
  per worker: workers / rate minus the closed-loop run's own time (measured here, median of
  30 runs before the study starts); the median of each worker's own cycle, claim to
  next claim (``sdre_claims.claimed_at``), minus that time; and the median of each cycle
  minus its own trial's objective time (logged by the worker): the overhead trial by trial;
- where the CPU went over that window, in ms per trial: ``serve``, the workers, the
  database server's processes (PostgreSQL's ``postgres``; SQLite is inside the workers),
  and what the 2 cores had left;
- every REST call the dashboard and a user make, p50/p99 under ``--clients`` concurrent
  clients (``benchmarks/load.py``'s pollers) while the workers keep writing;
- the study page in Chromium: seconds from navigation until the history, best gains and
  best run are drawn, and until every chart is (skipped without Chromium);
- optuna-dashboard's own study request (``/api/studies/{id}``): seconds and bytes;
- the database's size and the peak resident memory of ``serve`` and of each worker;
- on PostgreSQL, how much of the load's window its autovacuum was running, and on what
  (sampled from ``pg_stat_activity``): a vacuum of a just-grown table shares the cores.

    python -m benchmarks.study_scale --trials 10000                     # SQLite, a table
    python -m benchmarks.study_scale --trials 100000 --checkpoints 1000,10000,100000 --json
    python -m benchmarks.study_scale --db postgresql://user@host/db --trials 10000
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import itertools
import json
import os
import platform
import re
import statistics
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa

from api.db import ClaimRow
from benchmarks.load import poll
from sdre_tune.local import CHROMIUM, CHROMIUM_ARGS, LocalService, start_service
from sim_core import get_scenario, simulate

#: What a dashboard and a user ask of a large study ({id}: the study; {seq} and {offset}
#: are filled at each checkpoint: an incremental poll and the last page of trials).
REQUESTS = (
    "/api/v1/studies?limit=50",
    "/api/v1/studies/{id}",
    "/api/v1/studies/{id}/summary?since={seq}",
    "/api/v1/studies/{id}/summary",
    "/api/v1/studies/{id}/best",
    "/api/v1/studies/{id}/export.yaml",
    "/api/v1/studies/{id}/trials?limit=100&offset={offset}",
    "/api/v1/studies/{id}/trials/{last}",
)


def closed_loop_seconds(duration: float, runs: int = 30) -> float:
    """The median time of the study's closed-loop run (the paper's gains) in this process."""
    sc = get_scenario("station", duration=duration)
    simulate(sc, sc.paper_gains)  # compile / load the kernel
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        simulate(sc, sc.paper_gains)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _status(path: str) -> dict[str, int]:
    out = {}
    for line in Path(path).read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(rest.split()[0]) * 1024
    return out


def _pids(server: LocalService) -> list[int]:
    """``serve``'s process id, then its workers'."""
    pid = server.proc.pid
    children = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                children.append(int(d.name))
    return [pid, *children]


def cpu_seconds(pid: int) -> float:
    """User plus system CPU seconds of process ``pid`` so far (``/proc/PID/stat``; 0 if
    it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _database_pids() -> list[int]:
    """PostgreSQL's processes on this machine (its postmaster and backends)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError):
                if (d / "comm").read_text().strip() == "postgres":
                    pids.append(int(d.name))
    return pids


def cpu_snapshot(server: LocalService) -> dict[str, Any]:
    """CPU seconds so far of ``serve``, its workers and the database server's processes,
    with the wall clock."""
    pid, *workers = _pids(server)
    return {
        "at": time.perf_counter(),
        "wall": dt.datetime.now(dt.UTC),
        "serve": {pid: cpu_seconds(pid)},
        "workers": {w: cpu_seconds(w) for w in workers},
        "database": {d: cpu_seconds(d) for d in _database_pids()},
    }


def cpu_per_trial(a: dict[str, Any], b: dict[str, Any], trials: int) -> dict[str, float]:
    """Milliseconds of CPU per finished trial between two ``cpu_snapshot``s, by part, and
    what the machine's cores had left (idle)."""
    out: dict[str, float] = {}
    for part in ("serve", "workers", "database"):
        # A process that started in the window (a backend for a new pooled connection)
        # spent all its CPU in it; one that ended in it is not seen (none here do).
        spent = sum(cpu - a[part].get(p, 0.0) for p, cpu in b[part].items())
        out[part] = 1e3 * spent / max(trials, 1)
    cores = os.cpu_count() or 1
    out["idle"] = 1e3 * cores * (b["at"] - a["at"]) / max(trials, 1) - sum(out.values())
    return out


def _engine(url: str) -> sa.Engine:
    """An engine on the benchmark's database (a bare ``postgresql://`` URL through
    psycopg 3, the driver the project installs)."""
    return sa.create_engine(url.replace("postgresql://", "postgresql+psycopg://", 1))


#: A worker's line for a finished trial, with the objective's own time (``api.worker``).
_EVALUATED = re.compile(r"study (\d+) trial (\d+): .* \(evaluated in ([0-9.]+) ms\)")


def evaluation_seconds(log: str, study_id: int) -> dict[int, float]:
    """Each trial's objective time (its draws, closed-loop run and metrics) by trial number,
    from the workers' lines in ``serve``'s log."""
    out: dict[int, float] = {}
    for m in _EVALUATED.finditer(log):
        if int(m.group(1)) == study_id:
            out[int(m.group(2))] = float(m.group(3)) / 1e3
    return out


def cycle_overhead(
    url: str,
    since: dt.datetime,
    until: dt.datetime,
    sim: float,
    evaluated: dict[int, float] | None = None,
) -> dict[str, Any]:
    """Each worker's cycle, one claim to its next (the claim, ask, closed-loop run, tell
    and store of one trial), for the claims made between ``since`` and ``until``, in ms:
    median and p90 minus the closed-loop run's time ``sim`` (timed apart, before the
    study), and, with ``evaluated`` (``evaluation_seconds``), median and p90 of each cycle
    minus its own trial's objective time, with that time's median.

    Why both: this machine's speed drifts by a third over minutes, so a closed loop timed
    once before the study can misstate the overhead by as much; a trial's own objective
    time is taken in the same seconds as its cycle (and holds the sampler's draws and the
    metrics besides the closed loop, so the second figure is if anything low)."""
    engine = _engine(url)
    try:
        with engine.connect() as c:
            rows = c.execute(
                sa.select(ClaimRow.worker, ClaimRow.claimed_at, ClaimRow.trial_number)
                .where(ClaimRow.claimed_at >= since, ClaimRow.claimed_at < until)
                .order_by(ClaimRow.worker, ClaimRow.claimed_at)
            ).all()
    finally:
        engine.dispose()
    cycles: list[float] = []
    beyond: list[float] = []
    evals: list[float] = []
    for (w0, t0, n0), (w1, t1, _) in itertools.pairwise(rows):
        if w0 != w1:
            continue
        cycle = (t1 - t0).total_seconds()
        cycles.append(cycle)
        if evaluated is not None and n0 is not None and n0 in evaluated:
            beyond.append(cycle - evaluated[n0])
            evals.append(evaluated[n0])
    nan = float("nan")
    out: dict[str, Any] = {
        "cycles": len(cycles),
        "overhead_median_ms": 1e3 * (statistics.median(cycles) - sim) if cycles else nan,
        "overhead_p90_ms": 1e3 * (_p90(cycles) - sim) if cycles else nan,
    }
    if evaluated is not None:
        out.update(
            paired_cycles=len(beyond),
            evaluation_median_ms=1e3 * statistics.median(evals) if evals else nan,
            overhead_beyond_objective_median_ms=1e3 * statistics.median(beyond) if beyond else nan,
            overhead_beyond_objective_p90_ms=1e3 * _p90(beyond) if beyond else nan,
        )
    return out


def _p90(xs: list[float]) -> float:
    ys = sorted(xs)
    return ys[int(0.9 * (len(ys) - 1))]


#: What PostgreSQL's autovacuum workers are doing (``query`` reads "autovacuum: VACUUM
#: public.trials" and the like).
_AUTOVACUUM = sa.text("SELECT query FROM pg_stat_activity WHERE backend_type = 'autovacuum worker'")
#: Autovacuum's finished passes so far, by table (vacuums and analyzes).
_AUTOVACUUM_DONE = sa.text(
    "SELECT relname, autovacuum_count + autoanalyze_count FROM pg_stat_user_tables"
)


@contextlib.contextmanager
def autovacuum_watch(url: str, every: float = 0.25) -> Iterator[dict[str, Any]]:
    """Sample PostgreSQL's autovacuum workers every ``every`` s while the block runs; the
    dict it yields is filled at the end: samples taken, those with a worker running, how
    often each job was seen, and the passes autovacuum finished meanwhile by table (a
    short one falls between samples). Nothing to watch on SQLite (an empty dict)."""
    out: dict[str, Any] = {}
    if not url.startswith("postgresql"):
        yield out
        return
    engine = _engine(url)
    stop = threading.Event()
    jobs: Counter[str] = Counter()
    seen = [0, 0]

    def done() -> dict[str, int]:
        with engine.connect() as c:
            return {str(t): int(n) for t, n in c.execute(_AUTOVACUUM_DONE)}

    before = done()

    def sample() -> None:
        with engine.connect() as c:
            while not stop.wait(every):
                running = [str(q) for q in c.execute(_AUTOVACUUM).scalars()]
                c.rollback()  # each sample its own snapshot of the statistics
                seen[0] += 1
                seen[1] += bool(running)
                jobs.update(running)

    thread = threading.Thread(target=sample, name="autovacuum-watch", daemon=True)
    thread.start()
    try:
        yield out
    finally:
        stop.set()
        thread.join(10)
        passes = {t: n - before.get(t, 0) for t, n in done().items()}
        engine.dispose()
        out.update(
            samples=seen[0],
            with_autovacuum=seen[1],
            jobs=dict(jobs.most_common(8)),
            passes={t: n for t, n in passes.items() if n},
        )


def reset_peaks(server: LocalService) -> None:
    """Start each process's peak resident memory again from its current size (Linux's
    ``clear_refs`` 5), so that a checkpoint's peak is that checkpoint's, not an earlier
    optuna-dashboard request's."""
    for pid in _pids(server):
        with contextlib.suppress(OSError):
            Path(f"/proc/{pid}/clear_refs").write_text("5")


def memory(server: LocalService) -> dict[str, Any]:
    """Resident memory now and at peak (bytes) of ``serve`` and each of its workers, the
    peak since the last ``reset_peaks``."""
    pid, *children = _pids(server)
    serve = _status(f"/proc/{pid}/status")
    workers = []
    for c in children:
        try:
            workers.append(_status(f"/proc/{c}/status"))
        except OSError:
            continue
    return {
        "serve_rss": serve.get("VmRSS"),
        "serve_peak": serve.get("VmHWM"),
        "worker_rss": [w.get("VmRSS") for w in workers],
        "worker_peak": [w.get("VmHWM") for w in workers],
    }


def db_size(url: str, tmp: Path) -> int:
    """Bytes on disk: the SQLite file and its WAL, or PostgreSQL's database size."""
    if url.startswith("sqlite"):
        path = Path(url.removeprefix("sqlite:///"))
        return sum(p.stat().st_size for p in path.parent.glob(path.name + "*") if p.is_file())
    engine = _engine(url)
    with engine.connect() as c:
        size = int(c.scalar(sa.text("SELECT pg_database_size(current_database())")) or 0)
    engine.dispose()
    return size


def page_seconds(base: str, sid: int) -> dict[str, float] | None:
    """Seconds from opening the study page until the history, the best gains and the best
    run are drawn (``first_s``: what the page draws first) and until every chart is, the
    parallel coordinates, drawn once scrolled to, last (``all_s``: scrolled to at once)."""
    if not (Path(CHROMIUM).exists()):
        return None
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True)
        page = b.new_page(viewport={"width": 1400, "height": 900})
        t0 = time.perf_counter()
        page.goto(f"{base}/studies/{sid}")
        page.wait_for_function(
            "(document.getElementById('history').data || []).length > 0 && "
            "document.querySelectorAll('#error-table tbody tr').length >= 6",
            timeout=120_000,
            polling=50,
        )
        first = time.perf_counter() - t0
        # The parallel coordinates are drawn once scrolled to (study.js).
        page.locator("#weights").scroll_into_view_if_needed()
        page.wait_for_function(
            "(document.getElementById('weights').data || []).length === 1",
            timeout=120_000,
            polling=50,
        )
        seconds = time.perf_counter() - t0
        b.close()
    return {"first_s": first, "all_s": seconds}


def optuna_dashboard(base: str, optuna_id: int) -> dict[str, float]:
    """optuna-dashboard's study request (what its study page loads first)."""
    t0 = time.perf_counter()
    r = httpx.get(f"{base}/api/studies/{optuna_id}?after=0", timeout=600)
    return {"seconds": time.perf_counter() - t0, "bytes": len(r.content), "status": r.status_code}


def checkpoint(
    server: LocalService,
    url: str,
    tmp: Path,
    sid: int,
    args: argparse.Namespace,
    last: bool = False,
) -> dict[str, Any]:
    """Everything measured at one checkpoint (the workers keep writing meanwhile);
    optuna-dashboard's request at each one or only at the ``last``
    (``--optuna-dashboard``: it leaves memory behind in ``serve``)."""
    s = server.get(f"/api/v1/studies/{sid}").json()
    n = s["n_done"]
    paths = tuple(
        p.replace("{seq}", str(max(0, n - 20)))
        .replace("{offset}", str(max(0, n - 100)))
        .replace("{last}", str(max(0, n - 1 - 2 * args.workers)))
        for p in REQUESTS
    )
    reset_peaks(server)
    with autovacuum_watch(url) as vacuum:
        load = asyncio.run(poll(server.url, sid, args.clients, args.load_seconds, 0.5, paths))
    out: dict[str, Any] = {
        "finished": n,
        "requests": {p: f for p, f in load["per_path"].items()},
        "requests_p99_ms": load["p99_ms"],
        "requests_max_ms": load["max_ms"],
        "slowest": load["slowest"],
        "requests_per_s": load["requests_per_s"],
        "request_errors": load["errors"],
        "error_samples": load["error_samples"],
        "autovacuum": vacuum or None,
    }
    out["page_s"] = None if args.no_browser else page_seconds(server.url, sid)
    # serve's own memory (the requests, the page) before optuna-dashboard's request, which
    # builds every trial in memory, and then with it.
    out["memory"] = memory(server)
    if args.optuna_dashboard == "each" or last:
        out["optuna_dashboard"] = optuna_dashboard(server.url, s["optuna_study_id"])
        out["memory_with_optuna_dashboard"] = memory(server)
    out["db_bytes"] = db_size(url, tmp)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Build the study, measuring at each checkpoint; returns the figures."""
    checkpoints = sorted({int(c) for c in args.checkpoints.split(",") if c} | {args.trials})
    checkpoints = [c for c in checkpoints if c <= args.trials]
    sim = closed_loop_seconds(args.duration)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        url = args.db or f"sqlite:///{tmp / 'scale.db'}"
        server = start_service(url, tmp, workers=args.workers)
        results: list[dict[str, Any]] = []
        try:
            body = {
                "name": f"scale-{os.getpid()}",
                "scenarios": ["station"],
                "sampler": "random",
                "n_trials": args.trials,
                "seed": 0,
                "duration": args.duration,
                "pruner": "none",
            }
            r = server.post("/api/v1/studies", json=body)
            r.raise_for_status()
            sid = r.json()["id"]
            t_last, n_last = time.perf_counter(), 0
            cpu_last = cpu_snapshot(server)
            for target in checkpoints:
                while True:
                    s = server.get(f"/api/v1/studies/{sid}").json()
                    if s["n_done"] >= target or s["state"] not in ("queued", "running"):
                        break
                    time.sleep(1.0)
                now = time.perf_counter()
                cpu_now = cpu_snapshot(server)
                rate = (s["n_done"] - n_last) / (now - t_last)
                per_worker = args.workers / rate if rate > 0 else float("nan")
                print(
                    f"  {s['n_done']} trials: {rate:.1f}/s, {1e3 * (per_worker - sim):.1f} ms "
                    "overhead per trial per worker; measuring ...",
                    flush=True,
                )
                row = checkpoint(server, url, tmp, sid, args, last=target == checkpoints[-1])
                row.update(
                    trials_per_s=rate,
                    trial_s_per_worker=per_worker,
                    overhead_ms=1e3 * (per_worker - sim),
                    cpu_ms_per_trial=cpu_per_trial(cpu_last, cpu_now, s["n_done"] - n_last),
                    **cycle_overhead(
                        url,
                        cpu_last["wall"],
                        cpu_now["wall"],
                        sim,
                        evaluation_seconds(server.log.read_text(), sid),
                    ),
                )
                results.append(row)
                if args.json:  # each checkpoint as it is measured: a cut-off run keeps them
                    print(json.dumps({"checkpoint": row}), flush=True)
                # The next window starts after the measurement (its load slows the workers).
                t_last, n_last = (
                    time.perf_counter(),
                    server.get(f"/api/v1/studies/{sid}").json()["n_done"],
                )
                cpu_last = cpu_snapshot(server)
            log = server.log.read_text()
        finally:
            server.stop(60)
    return {
        "database": "postgresql" if url.startswith("postgresql") else "sqlite",
        "workers": args.workers,
        "clients": args.clients,
        "load_seconds": args.load_seconds,
        "duration": args.duration,
        "closed_loop_ms": 1e3 * sim,
        "checkpoints": results,
        "locked_errors_in_log": log.count("database is locked"),
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
        },
    }


def _page(p: dict[str, float] | None) -> str:
    """``page_seconds``'s figures for the table: first draw / every chart."""
    return "n/a" if p is None else f"{p['first_s']:.2f} / {p['all_s']:.2f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", default=None, help="database URL (default: a fresh SQLite file)")
    ap.add_argument("--trials", type=int, default=10_000)
    ap.add_argument("--checkpoints", default="1000,10000,100000")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--load-seconds", type=float, default=15.0)
    ap.add_argument("--duration", type=float, default=1.0, help="closed-loop seconds")
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument(
        "--optuna-dashboard",
        choices=("each", "last"),
        default="each",
        help="ask optuna-dashboard for the study at each checkpoint or only the last (what "
        "it reads stays in serve's memory, so 'last' shows serve's own memory as it grows)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.trials < 1 or args.workers < 1 or args.clients < 1:
        ap.error("--trials, --workers and --clients must be at least 1")
    out = run(args)
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"{out['database']}, {out['workers']} workers, closed loop {out['closed_loop_ms']:.1f} ms"
        f", {out['clients']} clients polling during each measurement"
    )
    for c in out["checkpoints"]:
        mem = c["memory"]
        od = c.get("optuna_dashboard")
        od_text = "not asked"
        if od is not None:
            od_peak = (c["memory_with_optuna_dashboard"]["serve_peak"] or 0) / 1e6
            od_text = (
                f"{od['seconds']:.2f} s {od['bytes'] / 1e6:.1f} MB (serve peak {od_peak:.0f} MB "
                "with it)"
            )
        cpu = ", ".join(f"{k} {v:.1f}" for k, v in c["cpu_ms_per_trial"].items())
        print(
            f"{c['finished']:>7} trials: {c['trials_per_s']:.1f} trials/s, overhead "
            f"{c['overhead_ms']:.1f} ms/trial/worker (median cycle "
            f"{c['overhead_median_ms']:.1f}, p90 {c['overhead_p90_ms']:.1f}; beyond each "
            f"trial's objective {c['overhead_beyond_objective_median_ms']:.1f}, p90 "
            f"{c['overhead_beyond_objective_p90_ms']:.1f}); CPU ms/trial: "
            f"{cpu}; requests p99 {c['requests_p99_ms']:.0f} ms "
            f"({c['request_errors']} errors); page {_page(c['page_s'])}; "
            f"optuna-dashboard {od_text}; db "
            f"{c['db_bytes'] / 1e6:.0f} MB; serve peak {(mem['serve_peak'] or 0) / 1e6:.0f} MB, "
            f"workers peak {[round((w or 0) / 1e6) for w in mem['worker_peak']]} MB"
        )
        for p, f in c["requests"].items():
            print(f"      {p}: p50 {f['p50_ms']:.1f} ms, p99 {f['p99_ms']:.1f} ms")


if __name__ == "__main__":
    main()
