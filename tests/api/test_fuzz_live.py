"""Schemathesis against a running ``serve`` (real uvicorn, 2 workers) over HTTP, with the
10 s client timeout: no server error and no timeout on any operation. A smaller budget than
the benchmark's (``benchmarks/fuzz_service.py``: at least 3,000 cases; README)."""

from __future__ import annotations

from pathlib import Path

from benchmarks.fuzz_service import fuzz, seed_service
from sdre_tune.local import start_service
from tests.api.test_fuzz import LABELS


def test_a_running_service_answers_every_generated_request_in_time(tmp_path: Path) -> None:
    server = start_service(f"sqlite:///{tmp_path / 'fuzz.db'}", tmp_path, workers=2)
    try:
        seed_service(server.url)
        out = fuzz(server.url, cases=6, timeout=10.0)
    finally:
        server.stop()
    assert sorted(out["operations"]) == sorted(LABELS)
    assert out["failures"] == [], out["failures"][:5]
    assert out["cases"] >= 6 * len(LABELS)
    print(f"\n{out['cases']} cases against a running serve: no server error, no timeout")
