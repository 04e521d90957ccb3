"""Load on the API: N concurrent clients polling while workers write trials.

Starts ``sdre-tune serve`` (the API and its workers) on a free port and a fresh database,
queues a study that keeps the workers busy, then runs N clients that each poll, as fast as
the server answers, the studies list, the study and a page of its trials (the dashboard's
requests), each waiting ``--interval`` seconds between requests (0: as fast as the server
answers, a saturation test where the latency is mostly queueing). Prints the latency
percentiles, the request rate, the errors and how many trials the workers finished meanwhile.

    python benchmarks/load.py                                  # SQLite, 50 clients, 30 s
    python benchmarks/load.py --db postgresql://user@host/db   # an (empty) PostgreSQL database
    python benchmarks/load.py --clients 50 --seconds 30 --workers 2 --interval 0 --json
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import platform
import random
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np

from sdre_tune.local import LocalService, start_service

#: The requests one polling client cycles through (the dashboard's own).
PATHS = ("/api/v1/studies?limit=50", "/api/v1/studies/{id}", "/api/v1/studies/{id}/trials?limit=50")


async def _client(
    base: str,
    sid: int,
    until: float,
    interval: float,
    lat: list[tuple[int, float, float, float, float]],
    errors: list[str],
    paths: tuple[str, ...] = PATHS,
) -> None:
    """One polling client; appends (path index, latency, time to the response's headers,
    the server's own ``Server-Timing``, when it was sent), in seconds, for each answered
    request."""
    # aiohttp, not httpx: the 50 clients share this one process and its event loop, and with
    # httpx they took 7.7-9.9 ms of CPU a request (about half a core of the 2 at 70
    # requests/s) against 1.7 ms with aiohttp, measured in one run each (2026-12-17, Intel):
    # a client that busy measures its own queueing as the server's latency.
    timeout = aiohttp.ClientTimeout(total=30)
    async with aiohttp.ClientSession(base_url=base, timeout=timeout) as http:
        # Independent dashboards do not start in the same millisecond: spread the first
        # requests over one interval (a burst of 50 at t = 0 measures only that burst).
        await asyncio.sleep(random.uniform(0.0, interval))
        i = 0
        # Each client starts its round of the paths at a random one: clients that all begin
        # with the first path stay in step and ask for the costly paths together (measured
        # at 100,012 trials: 293 ms p50 before the export's headers against 7.5 ms before
        # the studies list's; from random starts, 80-100 ms before every path alike).
        phase = random.randrange(len(paths))
        # At least one round of the paths per client, however slow the machine: on a slow
        # one a fixed window can end after each client's first answer, and the load never
        # reached the later paths (a CI machine once counted exactly 50 for 50 clients).
        while time.perf_counter() < until or i < len(paths):
            kind = (i + phase) % len(paths)
            path = paths[kind].format(id=sid)
            i += 1
            t0 = time.perf_counter()
            try:
                async with http.get(path) as r:
                    headers_at = time.perf_counter()
                    app_s = _server_timing(r.headers.get("server-timing", ""))
                    body = await r.read()
                    if r.status == 200:
                        if r.content_type == "application/json":
                            json.loads(body)
                    else:
                        errors.append(f"{path}: {r.status} {body[:200]!r}")
            except (aiohttp.ClientError, TimeoutError, ValueError) as exc:
                errors.append(f"{path}: {type(exc).__name__}: {exc}")
                continue
            lat.append((kind, time.perf_counter() - t0, headers_at - t0, app_s, t0))
            if interval > 0:
                await asyncio.sleep(interval)


def _server_timing(header: str) -> float:
    """The ``app;dur=<ms>`` of a Server-Timing header, in s (NaN without one)."""
    for part in header.split(","):
        name, _, rest = part.strip().partition(";")
        if name == "app" and rest.startswith("dur="):
            try:
                return float(rest[4:]) / 1e3
            except ValueError:
                break
    return float("nan")


def _percentiles(xs: list[float], prefix: str = "") -> dict[str, float]:
    """p50 and p99 in ms of ``xs`` (s), NaNs dropped; NaN when nothing is left."""
    a = np.array(xs, dtype=float) * 1e3
    a = a[~np.isnan(a)]
    if not a.size:
        return {f"{prefix}p50_ms": float("nan"), f"{prefix}p99_ms": float("nan")}
    return {
        f"{prefix}p50_ms": float(np.percentile(a, 50)),
        f"{prefix}p99_ms": float(np.percentile(a, 99)),
    }


async def poll(
    base: str,
    sid: int,
    clients: int,
    seconds: float,
    interval: float,
    paths: tuple[str, ...] = PATHS,
) -> dict[str, Any]:
    """Run ``clients`` pollers for ``seconds``, each cycling through ``paths`` (``{id}``: the
    study) at least once; latency figures in milliseconds, and the time the load really took
    (longer than ``seconds`` when one round of the paths takes longer).

    Beside each latency (the request sent to its body read), ``ttfb_``: until the response's
    headers arrived, and ``app_``: the server's own time (its ``Server-Timing``). The gap
    between them is waiting: the server's event loop busy with other requests before this
    one, the transfer, and this process's own loop busy with other clients' answers."""
    lat: list[tuple[int, float, float, float, float]] = []
    errors: list[str] = []
    # The generator's own full collections (100 ms and more with the modules a benchmark
    # loads) would stall every client at once and count as the server's latency.
    gc.collect()
    gc.freeze()
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    until = t0 + seconds
    await asyncio.gather(
        *(_client(base, sid, until, interval, lat, errors, paths) for _ in range(clients))
    )
    elapsed = time.perf_counter() - t0
    # The load generator's own CPU: it shares the machine with the server it measures.
    client_cpu = time.process_time() - cpu0
    ms = np.array([x[1] for x in lat]) * 1e3 if lat else np.array([np.nan])
    per_path = {}
    for k, p in enumerate(paths):
        mine = [x for x in lat if x[0] == k]
        if mine:
            per_path[p] = {
                **_percentiles([x[1] for x in mine]),
                **_percentiles([x[2] for x in mine], "ttfb_"),
                **_percentiles([x[3] for x in mine], "app_"),
            }
    return {
        **_percentiles([x[2] for x in lat], "ttfb_"),
        **_percentiles([x[3] for x in lat], "app_"),
        "per_path": per_path,
        "clients": clients,
        "seconds": seconds,
        "interval_s": interval,
        "elapsed_s": elapsed,
        "requests": len(lat),
        "requests_per_s": len(lat) / elapsed,
        "client_cpu_ms_per_request": client_cpu / max(len(lat), 1) * 1e3,
        "errors": len(errors),
        "error_samples": errors[:5],
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(np.max(ms)),
        "slowest": _slowest(lat, paths, t0),
    }


def _slowest(
    lat: list[tuple[int, float, float, float, float]], paths: tuple[str, ...], t0: float
) -> dict[str, Any]:
    """The slowest 1 % of the requests (those that make the p99): when each was sent (s
    into the load), its path, latency and the server's own time, in ms; and how many
    distinct 0.5 s windows they were sent in. Why: a tail of a few windows is one stall of
    the machine or the event loop that every client waited through (a cold start, a
    collector pass, a vacuum), a tail spread over the whole load is steady queueing."""
    worst = sorted(lat, key=lambda x: x[1], reverse=True)[: max(1, len(lat) // 100)]
    return {
        "windows": len({int((x[4] - t0) / 0.5) for x in worst}),
        "requests": [
            {
                "at_s": round(x[4] - t0, 3),
                "path": paths[x[0]],
                "ms": round(1e3 * x[1], 1),
                "app_ms": round(1e3 * x[3], 1),
            }
            for x in sorted(worst, key=lambda x: x[4])
        ],
    }


def _first_trials(server: LocalService, study_path: str, deadline_s: float) -> int:
    """Wait until the workers have finished a trial and return how many are done.

    The load is measured while the workers write, so it starts only once they do: a worker
    imports the engine and loads its compiled kernels first, which takes from under a second
    to tens of seconds depending on how busy the machine is (a fixed sleep was not enough on
    a loaded CI host, and the window then saw no trial written)."""
    t_end = time.monotonic() + deadline_s
    while True:
        n_done = int(server.get(study_path).json()["n_done"])
        if n_done > 0:
            return n_done
        if time.monotonic() > t_end:
            raise RuntimeError(f"no trial finished within {deadline_s:g} s of queueing the study")
        time.sleep(0.2)


def run(
    db: str | None, clients: int, seconds: float, workers: int, interval: float = 0.5
) -> dict[str, Any]:
    """Start the service, load it, stop it; returns the figures."""
    with tempfile.TemporaryDirectory() as tmp:
        url = db or f"sqlite:///{Path(tmp) / 'load.db'}"
        # A long lease, as in production: this measures the API, not the reaper.
        server = start_service(url, Path(tmp), workers=workers)
        base, log = server.url, server.log
        try:
            body = {
                "name": f"load-{os.getpid()}",
                "scenarios": ["station"],
                "sampler": "random",
                "n_trials": 100_000,
                "duration": 10.0,
            }
            sid = server.post("/api/v1/studies", json=body).json()["id"]
            before = _first_trials(server, f"/api/v1/studies/{sid}", deadline_s=180.0)
            out = asyncio.run(poll(base, sid, clients, seconds, interval))
            after = server.get(f"/api/v1/studies/{sid}").json()["n_done"]
            out["trials_written"] = after - before
            out["workers"] = workers
            out["database"] = "postgresql" if url.startswith("postgresql") else "sqlite"
            out["locked_errors_in_log"] = log.read_text().count("database is locked")
        finally:
            server.stop(60)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", default=None, help="database URL (default: a fresh SQLite file)")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--interval", type=float, default=0.5, help="s between a client's requests")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = run(args.db, args.clients, args.seconds, args.workers, args.interval)
    out["machine"] = {
        "cpu": platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"{out['database']}: {out['clients']} clients (every {out['interval_s']:g} s) for "
        f"{out['elapsed_s']:.1f} s with "
        f"{out['workers']} workers writing ({out['trials_written']} trials meanwhile)\n"
        f"  {out['requests']} requests ({out['requests_per_s']:.0f}/s), errors {out['errors']}, "
        f"'database is locked' in the server log: {out['locked_errors_in_log']}\n"
        f"  latency p50 {out['p50_ms']:.1f} ms, p99 {out['p99_ms']:.1f} ms, "
        f"max {out['max_ms']:.1f} ms\n"
        f"  headers arrived p50 {out['ttfb_p50_ms']:.1f} ms, p99 {out['ttfb_p99_ms']:.1f} ms; "
        f"the server's own time (Server-Timing) p50 {out['app_p50_ms']:.1f} ms, "
        f"p99 {out['app_p99_ms']:.1f} ms\n"
        f"  the clients' own CPU: {out['client_cpu_ms_per_request']:.1f} ms a request"
    )
    for p, f in out["per_path"].items():
        print(
            f"    {p}: p50 {f['p50_ms']:.1f} ms, p99 {f['p99_ms']:.1f} ms "
            f"(server p50 {f['app_p50_ms']:.1f}, p99 {f['app_p99_ms']:.1f})"
        )
    for e in out["error_samples"]:
        print("  error:", e)


if __name__ == "__main__":
    main()
