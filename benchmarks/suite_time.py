"""The test suite's wall time, run after run: counts, failures and the slowest tests.

    python benchmarks/suite_time.py                       # ./test.sh once, here
    python benchmarks/suite_time.py --runs 5 --json       # five runs in a row, JSON
    python benchmarks/suite_time.py --checkout ../old --workers 0   # another checkout, serial

Each run is the README's test command (``./test.sh``, which sets up ``.venv`` and the system
programs, compiles the fast engine and runs pytest on every core) in ``--checkout``, with
``SDRE_TUNE_TEST_WORKERS`` set to ``--workers`` (``auto``: one pytest worker per core, ``0``:
one process) and pytest's JUnit report written to a temporary file, from which the counts and
the slowest tests are read. A run's wall time is the whole command's, set-up included (on a
checkout whose ``.venv`` is set up, the set-up is a check of a stamp). Nothing else should run
beside it: the figure is the machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any


def _report(xml: Path) -> dict[str, Any]:
    """Counts and per-test times from a JUnit report."""
    root = ET.parse(xml).getroot()
    tests: list[tuple[float, str]] = []
    counts = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0}
    bad: list[dict[str, str]] = []
    for case in root.iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        tests.append((float(case.get("time", 0.0)), name))
        problem = case.find("failure")
        if problem is None:
            problem = case.find("error")
        if problem is not None:
            kind = "failed" if problem.tag == "failure" else "errors"
            counts[kind] += 1
            bad.append(
                {"test": name, "kind": kind, "message": (problem.get("message") or "")[:300]}
            )
        elif case.find("skipped") is not None:
            counts["skipped"] += 1
        else:
            counts["passed"] += 1
    tests.sort(reverse=True)
    return {
        **counts,
        "tests": len(tests),
        "sum_of_test_times_s": round(sum(t for t, _ in tests), 1),
        "slowest": [{"s": round(t, 2), "test": n} for t, n in tests[:10]],
        "not_passed": bad[:30],
    }


def run_once(checkout: Path, workers: str, extra: list[str]) -> dict[str, Any]:
    """One ``./test.sh`` in ``checkout``: its wall time, exit code and JUnit figures."""
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        env = {**os.environ, "SDRE_TUNE_TEST_WORKERS": workers}
        args = ["bash", "test.sh", "-q", "-p", "no:cacheprovider", f"--junitxml={xml}", *extra]
        t0 = time.perf_counter()
        p = subprocess.run(args, cwd=checkout, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        out: dict[str, Any] = {"wall_s": round(wall, 1), "returncode": p.returncode}
        if xml.exists():
            out |= _report(xml)
        else:
            out["tail"] = (p.stdout + p.stderr)[-2000:]
        return out


def main(argv: list[str] | None = None) -> int:
    """Run the suite ``--runs`` times and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkout", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--runs", type=int, default=1, help="runs in a row (1 to 20)")
    ap.add_argument("--workers", default="auto", help="pytest workers: auto, 0 or a number")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("pytest_args", nargs="*", help="passed on to pytest (after --)")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= 20:
        ap.error("--runs must be between 1 and 20")
    if a.workers != "auto" and not (a.workers.isdigit() and int(a.workers) <= 64):
        ap.error("--workers must be auto or a whole number up to 64")
    if not (a.checkout / "test.sh").is_file():
        ap.error(f"--checkout {a.checkout}: no test.sh there")
    runs = []
    for i in range(a.runs):
        r = run_once(a.checkout, a.workers, a.pytest_args)
        runs.append(r)
        if not a.json:
            print(
                f"run {i + 1}: {r['wall_s']:.0f} s, rc {r['returncode']}, "
                f"{r.get('passed', '?')} passed, {r.get('failed', '?')} failed, "
                f"{r.get('errors', '?')} errors, {r.get('skipped', '?')} skipped",
                flush=True,
            )
    summary = {
        "machine": {"cores": os.cpu_count(), "python": sys.version.split()[0],
                    "platform": platform.platform()},
        "checkout": str(a.checkout),
        "workers": a.workers,
        "runs": runs,
        "all_passed": all(r["returncode"] == 0 and r.get("failed", 1) == 0 for r in runs),
    }  # fmt: skip
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        print("slowest tests of the last run:")
        for t in runs[-1].get("slowest", []):
            print(f"  {t['s']:7.2f} s  {t['test']}")
    return 0 if summary["all_passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
