"""The benchmarks' bad arguments: a one-line error and exit 2, before any work."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--at", "1k,2"], "--at takes study sizes separated by commas"),
        (["--at", "5"], "each size must be at least 12"),
        (["--db", "sqlite:///x.db"], "--db is for --at"),
        (["--trials", "3"], "--trials must be at least 20"),
    ],
)
def test_trial_overhead_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "-m", "benchmarks.trial_overhead", *args], message)


def _refused(command: list[str], message: str) -> None:
    r = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--a", "/nonexistent", "--b", "."], "/nonexistent is not a checkout of sdre-tune"),
        (["--a", ".", "--b", ".", "--rounds", "0"], "--rounds and --repeats must be at least 1"),
    ],
)
def test_engine_ab_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/engine_ab.py", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seeds", "1,x"], "--seeds: comma-separated integers, not '1,x'"),
        (["--seeds", "2,2"], "--seeds: each seed once, not '2,2'"),
        (["--loop", "[1]"], "--loop: an object of loop settings"),
        (["--loop", '{"solve_period": 5}'], "--loop: solve_period: Input should be less than"),
        (["--loop", '{"solve_period": 0.015}'], "solve_period must be a multiple of dt"),
        (["--loop", '{"nope": 1}'], "--loop: nope: Extra inputs are not permitted"),
    ],
)
def test_nav_study_rejects_bad_seeds(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/nav_study.py", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--periods", "0,x"], "--periods: comma-separated seconds, not '0,x'"),
        (["--periods", "0.02,0.02"], "--periods: each period once, not '0.02,0.02'"),
        (["--periods", "0.015"], "solve_period must be a multiple of dt = 0.01 s, got 0.015"),
        (["--periods", "-1"], "solve_period must be between 0 and 1 s"),
        (["--conditions", "0"], "--conditions and --repeats must be at least 1"),
        (["--tuned", "nope.yaml"], "--tuned: LABEL=FILE.yaml, not 'nope.yaml'"),
        (["--tuned", "x=nope.yaml"], "nope.yaml: no such gains file"),
    ],
)
def test_solve_period_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/solve_period.py", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--runs", "0"], "--runs must be between 1 and 20"),
        (["--workers", "many"], "--workers must be auto or a whole number"),
        (["--checkout", "/nonexistent"], "--checkout /nonexistent: no test.sh there"),
    ],
)
def test_suite_time_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/suite_time.py", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vehicles", "0"], "--vehicles, --k and --held-out must be at least 1"),
        (["--trials", "1"], "--trials at least 2"),
        (["--scale", "0"], "--scale must be in (0, 10]"),
        (["--tune-current", "-1"], "--current and --tune-current must be between 0 and 5"),
    ],
)
def test_identify_e2e_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/identify_e2e.py", *args], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--trials", "1"], "--trials must be at least 2"),
        (["--seeds", "0"], "--seeds between 1 and 20"),
    ],
)
def test_thrusters_rejects_bad_arguments(args: list[str], message: str) -> None:
    _refused([sys.executable, "benchmarks/thrusters.py", *args], message)


@pytest.mark.parametrize(
    ("command", "args", "message"),
    [
        ("warm_start.py", ["--cold", "1"], "trials must be at least 2"),
        ("warm_start.py", ["--n", "100", "--warm", "100"], "--n must be at least 1 and below"),
        ("robust_defaults.py", ["--k", "0"], "--k 1..256"),
        ("robust_defaults.py", ["--space", "wide"], "invalid choice: 'wide'"),
    ],
)
def test_start_benchmarks_reject_bad_arguments(command: str, args: list[str], message: str) -> None:
    _refused([sys.executable, f"benchmarks/{command}", *args], message)
