"""Fuzz a running service with schemathesis: every operation, generated valid and invalid
requests over HTTP with a client timeout, counting server errors and timeouts.

Starts ``sdre-tune serve --workers 2`` on a fresh SQLite file (a finished study and a
queued one behind the small ids Hypothesis tries first) unless ``--url`` names one. Each
operation gets ``--cases`` generated requests in each of the positive and negative modes
(an operation without input: positive only). A case fails on a 5xx or when no answer came
within ``--timeout`` seconds; a 429 is an answer (the queue's documented back-pressure).

    python benchmarks/fuzz_service.py --cases 75 --json   # 41 x 75 + ... >= 3,000 cases
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import requests

# Run as ``python benchmarks/fuzz_service.py`` from the checkout: its root holds ``benchmarks``.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdre_tune.local import LocalService, start_service

#: Two small studies, so that ids 1 and 2 exist: a finished one and a queued one.
SEED_STUDIES = (("fuzz-done", 3), ("fuzz-queued", 100_000))


def seed_service(url: str) -> None:
    """Create the studies the cases find behind small ids and wait for the first to end."""
    for name, n in SEED_STUDIES:
        body = {
            "name": name,
            "scenarios": ["station"],
            "n_trials": n,
            "duration": 5.0,
            "sampler": "random",
        }
        r = httpx.post(f"{url}/api/v1/studies", json=body, timeout=30)
        r.raise_for_status()
    deadline = time.monotonic() + 120
    while httpx.get(f"{url}/api/v1/studies/1", timeout=30).json()["state"] != "completed":
        if time.monotonic() > deadline:
            raise RuntimeError("the seed study did not finish in 2 minutes")
        time.sleep(0.5)
    # The queued one would keep the workers busy for good: it stays queued behind a cancel.
    httpx.post(f"{url}/api/v1/studies/2/cancel", timeout=30)


def fuzz(url: str, cases: int, timeout: float, seed: int = 0) -> dict[str, Any]:
    """Run the cases against ``url``; counts per operation and the failures found."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from schemathesis import GenerationMode

    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    session = requests.Session()
    out: dict[str, Any] = {"operations": {}, "failures": [], "cases": 0}

    def failure(label: str, mode: Any, **what: Any) -> None:
        out["failures"].append({"operation": label, "mode": mode.value, **what})

    def runner(op: Any, mode: Any, counts: dict[str, Any]) -> Any:
        """The cases of one operation in one mode (a closure: Hypothesis's ``given`` takes
        no function with defaults)."""

        @given(op.as_strategy(generation_mode=mode))
        @settings(
            max_examples=cases,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(case: Any) -> None:
            counts["cases"] += 1
            t0 = time.perf_counter()
            try:
                r = case.call(base_url=url, session=session, timeout=timeout)
            except requests.Timeout:
                failure(op.label, mode, error="timeout")
                return
            except requests.RequestException as exc:
                failure(op.label, mode, error=type(exc).__name__)
                return
            counts["max_seconds"] = max(counts["max_seconds"], time.perf_counter() - t0)
            key = str(r.status_code)
            counts["by_status"][key] = counts["by_status"].get(key, 0) + 1
            if r.status_code >= 500:
                failure(op.label, mode, status=r.status_code, body=r.text[:300])

        return run

    for result in schema.get_all_operations():
        op = result.ok()  # type: ignore[union-attr]
        has_input = any(len(x) for x in (op.path_parameters, op.query, op.body))
        modes = [GenerationMode.POSITIVE] + ([GenerationMode.NEGATIVE] if has_input else [])
        counts: dict[str, Any] = {"cases": 0, "by_status": {}, "max_seconds": 0.0}
        for mode in modes:
            runner(op, mode, counts)()
        out["operations"][op.label] = counts
        out["cases"] += counts["cases"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default=None, help="a running service (default: start one)")
    ap.add_argument("--cases", type=int, default=75, help="per operation and mode")
    ap.add_argument("--timeout", type=float, default=10.0, help="client timeout, s")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    server: LocalService | None = None
    with tempfile.TemporaryDirectory() as tmp:
        url = args.url
        if url is None:
            server = start_service(f"sqlite:///{tmp}/fuzz.db", Path(tmp), workers=2)
            url = server.url
            seed_service(url)
        t0 = time.perf_counter()
        try:
            out = fuzz(url, args.cases, args.timeout)
        finally:
            if server is not None:
                server.stop()
    out["seconds"] = time.perf_counter() - t0
    out["machine"] = {
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }
    out["args"] = vars(args)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for label, c in out["operations"].items():
        print(
            f"{label:70} {c['cases']:5d} cases, slowest {c['max_seconds']:.2f} s, {c['by_status']}"
        )
    print(f"{out['cases']} cases in {out['seconds']:.0f} s; failures: {len(out['failures'])}")
    for f in out["failures"][:20]:
        print("  ", f)


if __name__ == "__main__":
    main()
