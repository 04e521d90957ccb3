"""The settings object: read and validated once; a bad value is one line naming the variable."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from api.settings import DEFAULT_LEASE, Settings, SettingsError
from tests.cli.conftest import assert_one_line_error, run_cli
from tuner.defaults import DEFAULT_STORAGE


def test_defaults_without_environment() -> None:
    s = Settings.from_env({})
    assert s.db_url == DEFAULT_STORAGE and s.lease == DEFAULT_LEASE
    assert s.token is None and s.parent_pid is None
    assert s.service_url == "http://127.0.0.1:8000"
    assert s.summary_max_age == 1.0
    assert Settings.from_env({"SDRE_TUNE_SUMMARY_MAX_AGE": "0"}).summary_max_age == 0.0
    assert (s.max_jobs, s.max_jobs_per_token, s.inline_runs) == (32, 16, 2)
    jobs = Settings.from_env(
        {
            "SDRE_TUNE_MAX_JOBS": "4",
            "SDRE_TUNE_MAX_JOBS_PER_TOKEN": "2",
            "SDRE_TUNE_INLINE_RUNS": "0",
        }
    )
    assert (jobs.max_jobs, jobs.max_jobs_per_token, jobs.inline_runs) == (4, 2, 0)


def test_environment_is_read_and_options_win() -> None:
    env = {
        "SDRE_TUNE_DB": "sqlite:///x.db",
        "SDRE_TUNE_API_TOKEN": "tok",
        "SDRE_TUNE_LEASE_SECONDS": "2.5",
        "SDRE_TUNE_URL": "http://h:1/",
        "SDRE_TUNE_PARENT_PID": "42",
    }
    s = Settings.from_env(env)
    assert (s.db_url, s.token, s.lease, s.service_url, s.parent_pid) == (
        "sqlite:///x.db",
        "tok",
        2.5,
        "http://h:1",
        42,
    )
    assert Settings.from_env(env, lease=9.0, db_url=None).lease == 9.0
    assert Settings.from_env(env, lease=9.0, db_url=None).db_url == "sqlite:///x.db"


@pytest.mark.parametrize(
    ("var", "value", "needle"),
    [
        ("SDRE_TUNE_LEASE_SECONDS", "abc", "SDRE_TUNE_LEASE_SECONDS='abc': not a number"),
        (
            "SDRE_TUNE_LEASE_SECONDS",
            "0.5",
            "SDRE_TUNE_LEASE_SECONDS='0.5': must be seconds between 1",
        ),
        ("SDRE_TUNE_LEASE_SECONDS", "nan", "between 1 and 3600"),
        ("SDRE_TUNE_LEASE_SECONDS", "1e9", "between 1 and 3600"),
        ("SDRE_TUNE_PARENT_PID", "-3", "SDRE_TUNE_PARENT_PID='-3': must be a positive integer"),
        ("SDRE_TUNE_URL", "ftp://x", "must start with http:// or https://"),
        ("SDRE_TUNE_WORKER_NICE", "-1", "SDRE_TUNE_WORKER_NICE='-1': must be an integer from 0"),
        ("SDRE_TUNE_WORKER_NICE", "20", "from 0 to 19"),
        ("SDRE_TUNE_WORKER_NICE", "low", "from 0 to 19"),
        ("SDRE_TUNE_SUMMARY_MAX_AGE", "soon", "SDRE_TUNE_SUMMARY_MAX_AGE='soon': not a number"),
        ("SDRE_TUNE_SUMMARY_MAX_AGE", "-1", "must be seconds from 0 to 60"),
        ("SDRE_TUNE_SUMMARY_MAX_AGE", "inf", "must be seconds from 0 to 60"),
        ("SDRE_TUNE_WORKER_IDLE", "maybe", "SDRE_TUNE_WORKER_IDLE='maybe': must be 1 or 0"),
        ("SDRE_TUNE_MAX_JOBS", "0", "SDRE_TUNE_MAX_JOBS='0': must be an integer from 1 to 100000"),
        ("SDRE_TUNE_MAX_JOBS", "many", "from 1 to 100000"),
        ("SDRE_TUNE_MAX_JOBS_PER_TOKEN", "-2", "from 1 to 100000"),
        (
            "SDRE_TUNE_INLINE_RUNS",
            "65",
            "SDRE_TUNE_INLINE_RUNS='65': must be an integer from 0 to 64",
        ),
    ],
)
def test_bad_values_are_refused(var: str, value: str, needle: str) -> None:
    with pytest.raises(SettingsError) as err:
        Settings.from_env({var: value})
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("command", ["serve", "worker"])
@pytest.mark.parametrize("value", ["abc", "0.5"])
def test_a_bad_lease_stops_the_service_at_start(command: str, value: str, tmp_path: Path) -> None:
    proc = run_cli(
        command,
        "--db",
        f"sqlite:///{tmp_path / 'x.db'}",
        cwd=tmp_path,
        env={"SDRE_TUNE_LEASE_SECONDS": value},
    )
    assert_one_line_error(proc, f"SDRE_TUNE_LEASE_SECONDS={value!r}")
    assert "between 1 and 3600" in proc.stderr
    assert not (tmp_path / "x.db").exists()  # refused before anything was set up


def test_a_bad_service_url_is_one_line(tmp_path: Path) -> None:
    proc = run_cli("studies", "list", cwd=tmp_path, env={"SDRE_TUNE_URL": "localhost:8000"})
    assert_one_line_error(proc, "service URL must start with http://")


@pytest.mark.parametrize(
    ("env", "args", "nice", "idle"),
    [
        ({}, [], 10, True),
        ({"SDRE_TUNE_WORKER_NICE": "3"}, ["--nice", "7"], 7, True),
        ({"SDRE_TUNE_WORKER_IDLE": "off"}, [], 10, False),
        ({"SDRE_TUNE_WORKER_IDLE": "0"}, ["--idle"], 10, True),
        ({}, ["--no-idle"], 10, False),
    ],
)
def test_a_worker_runs_at_its_niceness_and_policy(
    env: dict[str, str], args: list[str], nice: int, idle: bool, tmp_path: Path
) -> None:
    """Workers step aside for the API on a shared machine: ``Settings.worker_nice`` (a
    process can only raise its niceness, so one started nicer than asked stays so) and
    ``Settings.worker_idle`` (the kernel gives the API the core the moment it wakes). The
    worker's log line says both, read back from the kernel."""
    proc = run_cli(
        "worker",
        "--db",
        f"sqlite:///{tmp_path / 'n.db'}",
        "--exit-when-idle",
        *args,
        cwd=tmp_path,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"(nice {max(nice, os.nice(0))}" in proc.stderr
    if hasattr(os, "SCHED_IDLE"):  # Linux; elsewhere the policy is not there to take
        assert ("SCHED_IDLE)" in proc.stderr) is idle, proc.stderr


def test_settings_read_the_idle_policy_words() -> None:
    for word, want in [("1", True), ("TRUE", True), ("on", True), ("no", False), ("0", False)]:
        assert Settings.from_env({"SDRE_TUNE_WORKER_IDLE": word}).worker_idle is want
    assert Settings.from_env({}).worker_idle is True


def test_a_bad_worker_niceness_is_one_line(tmp_path: Path) -> None:
    proc = run_cli("worker", "--db", f"sqlite:///{tmp_path / 'n.db'}", "--nice", "25", cwd=tmp_path)
    assert_one_line_error(proc, "--nice")
