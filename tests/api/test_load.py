"""50 concurrent API clients polling while workers write: no errors (benchmarks/load.py).

The latencies are the benchmark's to report; this test only holds the service to zero errors
and no "database is locked" under that load, on both backends.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]


def _load_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("load_bench", ROOT / "benchmarks" / "load.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fifty_clients_while_workers_write(db_url: str) -> None:
    out = _load_module().run(db_url, clients=50, seconds=6.0, workers=2)
    assert out["errors"] == 0, out["error_samples"]
    assert out["locked_errors_in_log"] == 0
    # Every client went through every path once at least (errors are not counted as requests).
    assert out["requests"] >= 50 * 3 and out["trials_written"] > 0
    # The tail it reports is the slowest 1 %, each with when it was sent and its path.
    worst = out["slowest"]["requests"]
    assert len(worst) == max(1, out["requests"] // 100)
    assert min(w["ms"] for w in worst) >= out["p50_ms"] - 0.1
    assert 1 <= out["slowest"]["windows"] <= len(worst)
    assert all(0 <= w["at_s"] <= out["elapsed_s"] and w["path"] for w in worst)
    print(
        f"\nload ({out['database']}): {out['requests']} requests, p50 {out['p50_ms']:.0f} ms, "
        f"p99 {out['p99_ms']:.0f} ms, {out['trials_written']} trials written"
    )
