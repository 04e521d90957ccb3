"""The service's configuration: one object, read from the environment and validated once.

Every setting of the service and its CLI lives here, with its environment variable, default
and accepted range. A process reads ``Settings.from_env()`` once at start (the ``serve``,
``worker`` and ``studies`` commands, or ``create_app`` when embedded) and passes the object
(or its fields) on explicitly; nothing else reads these variables. A bad value is a
``SettingsError`` with one line naming the variable and what it accepts, so a misconfigured
service refuses to start instead of running on a default the user did not ask for.

A new setting: a field here, its variable in ``ENV``, its check in ``from_env``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tuner.defaults import DEFAULT_STORAGE

#: Where the CLI looks for the service unless told.
DEFAULT_SERVICE_URL = "http://127.0.0.1:8000"

#: Default lease: a claim not renewed for this many seconds is taken back.
DEFAULT_LEASE = 60.0

#: Accepted lease range, seconds (below 1 s the heartbeats would hammer the database).
LEASE_RANGE = (1.0, 3600.0)

#: The environment variable of each field.
ENV = {
    "db_url": "SDRE_TUNE_DB",
    "token": "SDRE_TUNE_API_TOKEN",
    "lease": "SDRE_TUNE_LEASE_SECONDS",
    "service_url": "SDRE_TUNE_URL",
    "parent_pid": "SDRE_TUNE_PARENT_PID",
    "worker_nice": "SDRE_TUNE_WORKER_NICE",
    "worker_idle": "SDRE_TUNE_WORKER_IDLE",
    "summary_max_age": "SDRE_TUNE_SUMMARY_MAX_AGE",
    "max_jobs": "SDRE_TUNE_MAX_JOBS",
    "max_jobs_per_token": "SDRE_TUNE_MAX_JOBS_PER_TOKEN",
    "inline_runs": "SDRE_TUNE_INLINE_RUNS",
}

#: Defaults and accepted ranges of the job bounds (see ``Settings.max_jobs``).
DEFAULT_MAX_JOBS = 32
DEFAULT_MAX_JOBS_PER_TOKEN = 16
DEFAULT_INLINE_RUNS = 2
JOB_BOUND_RANGE = (1, 100_000)
INLINE_RUNS_RANGE = (0, 64)

#: Default niceness of a worker process (see ``Settings.worker_nice``).
DEFAULT_WORKER_NICE = 10

#: The words ``SDRE_TUNE_WORKER_IDLE`` accepts.
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")

#: Default and accepted range of ``Settings.summary_max_age``, seconds.
DEFAULT_SUMMARY_MAX_AGE = 1.0
SUMMARY_MAX_AGE_RANGE = (0.0, 60.0)


class SettingsError(ValueError):
    """A setting has a value the service cannot use; the message is one line."""


@dataclass(frozen=True)
class Settings:
    """The service's settings.

    Attributes
    ----------
    db_url : str
        Database URL: our queue tables and Optuna's storage (``SDRE_TUNE_DB``).
    token : str or None
        Bearer token every mutating request must carry (``SDRE_TUNE_API_TOKEN``); None: open.
    lease : float
        Seconds after which a worker's claim that was not renewed is taken back
        (``SDRE_TUNE_LEASE_SECONDS``, 1 to 3600).
    service_url : str
        The service the ``studies`` commands talk to (``SDRE_TUNE_URL``).
    parent_pid : int or None
        The ``sdre-tune serve`` that started this worker (``SDRE_TUNE_PARENT_PID``; ``serve``
        passes it on the command line).
    worker_nice : int
        Niceness a worker process takes on start (``SDRE_TUNE_WORKER_NICE``, 0 to 19;
        default 10). Why: on a machine the API shares with workers, the workers' closed loops
        took the cores from the API and a dashboard's requests waited behind them (p99 of
        the 50-client load 1.0 s); a nice worker still gets every core nobody else wants, so
        alone on a machine it runs as fast.
    worker_idle : bool
        Whether a worker also runs under Linux's ``SCHED_IDLE`` scheduling policy
        (``SDRE_TUNE_WORKER_IDLE``, 1/0, true/false, yes/no, on/off; default on; ignored
        where the platform has no such policy). Why: a nice worker still keeps a core
        until its time slice ends when the API wakes up, and the API's requests waited
        behind those slices; the kernel preempts an idle-policy task at once for any other
        task that wakes (50-client load on a running study, 2 workers on 2 cores: p99
        107-145 ms at nice 10, 74-140 ms at nice 19, 64-72 ms idle; 45-54 ms with the
        workers not running). An idle-policy task still gets a small share of a machine
        busy with other work, so its lease heartbeats go on.
    summary_max_age : float
        Seconds a running study's summary (``GET /studies/{id}/summary``) may be served as
        made, though trials have finished since (``SDRE_TUNE_SUMMARY_MAX_AGE``, 0 to 60;
        default 1; 0: always made afresh once the study changed). Why: a running study
        changes with every trial, so every page's first load and poll was made again, 40-75
        ms of the event loop each at 1,000-30,000 trials, and 50 pages asked more than the
        loop had. An answer is consistent as of its ``seq``, and a page's next poll (``since``
        that ``seq``) brings what came after, so a page is at most this much older.
    max_jobs : int
        Jobs (simulations, certifications) that may wait or run at once, over all clients
        (``SDRE_TUNE_MAX_JOBS``, 1 to 100000; default 32); past it a new one is answered 429
        with ``Retry-After``. Why a bound: each job holds the workers' time, and a client
        told "later" at once can tell that from a lost request.
    max_jobs_per_token : int
        The same per bearer token (``SDRE_TUNE_MAX_JOBS_PER_TOKEN``; default 16): one
        client's burst leaves room for the others. Without a token set, every client is the
        same one and this bound is the smaller of the two.
    inline_runs : int
        Short fast-engine simulations the API answers itself, at once
        (``SDRE_TUNE_INLINE_RUNS``, 0 to 64; default 2; 0: every simulation is a job). Past
        it, or over the inline budget (``api.jobs.INLINE_MAX_STEPS``), a simulation is a job.
    """

    db_url: str = DEFAULT_STORAGE
    token: str | None = None
    lease: float = DEFAULT_LEASE
    service_url: str = DEFAULT_SERVICE_URL
    parent_pid: int | None = None
    worker_nice: int = DEFAULT_WORKER_NICE
    worker_idle: bool = True
    summary_max_age: float = DEFAULT_SUMMARY_MAX_AGE
    max_jobs: int = DEFAULT_MAX_JOBS
    max_jobs_per_token: int = DEFAULT_MAX_JOBS_PER_TOKEN
    inline_runs: int = DEFAULT_INLINE_RUNS

    def __post_init__(self) -> None:
        _check_lease(self.lease, "lease")
        if not isinstance(self.db_url, str) or not self.db_url.strip():
            raise SettingsError("database URL is empty")
        if not self.service_url.startswith(("http://", "https://")):
            raise SettingsError(
                f"service URL must start with http:// or https://, got {self.service_url!r}"
            )
        if self.parent_pid is not None and self.parent_pid < 1:
            raise SettingsError(f"parent pid must be a positive integer, got {self.parent_pid}")
        if not 0 <= self.worker_nice <= 19:
            raise SettingsError(f"worker niceness must be 0 to 19, got {self.worker_nice}")
        _check_max_age(self.summary_max_age, "summary max age")
        for name, (low, high) in (
            ("max_jobs", JOB_BOUND_RANGE),
            ("max_jobs_per_token", JOB_BOUND_RANGE),
            ("inline_runs", INLINE_RUNS_RANGE),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and low <= v <= high):
                raise SettingsError(f"{name.replace('_', ' ')} must be {low} to {high}, got {v!r}")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> Settings:
        """Settings from ``environ`` (default ``os.environ``); ``overrides`` that are not None
        win (command-line options).

        Raises
        ------
        SettingsError
            A variable has a value outside what it accepts; the message names it.
        """
        env = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        raw = {f: env.get(var, "").strip() for f, var in ENV.items()}
        if raw["db_url"]:
            values["db_url"] = raw["db_url"]
        if raw["token"]:
            values["token"] = raw["token"]
        if raw["service_url"]:
            values["service_url"] = raw["service_url"].rstrip("/")
        if raw["lease"]:
            values["lease"] = _parse_lease(raw["lease"])
        if raw["parent_pid"]:
            if not raw["parent_pid"].isdigit() or int(raw["parent_pid"]) < 1:
                raise SettingsError(
                    f"{ENV['parent_pid']}={raw['parent_pid']!r}: must be a positive integer "
                    "(a process id)"
                )
            values["parent_pid"] = int(raw["parent_pid"])
        if raw["worker_nice"]:
            if not raw["worker_nice"].isdigit() or int(raw["worker_nice"]) > 19:
                raise SettingsError(
                    f"{ENV['worker_nice']}={raw['worker_nice']!r}: must be an integer from 0 to 19"
                )
            values["worker_nice"] = int(raw["worker_nice"])
        if raw["worker_idle"]:
            word = raw["worker_idle"].lower()
            if word not in _TRUE + _FALSE:
                raise SettingsError(
                    f"{ENV['worker_idle']}={raw['worker_idle']!r}: must be 1 or 0 "
                    "(true/false, yes/no, on/off)"
                )
            values["worker_idle"] = word in _TRUE
        if raw["summary_max_age"]:
            var = ENV["summary_max_age"]
            try:
                age = float(raw["summary_max_age"])
            except ValueError:
                raise SettingsError(
                    f"{var}={raw['summary_max_age']!r}: not a number; give seconds from 0 to 60"
                ) from None
            values["summary_max_age"] = _check_max_age(age, f"{var}={raw['summary_max_age']!r}")
        for name, (low, high) in (
            ("max_jobs", JOB_BOUND_RANGE),
            ("max_jobs_per_token", JOB_BOUND_RANGE),
            ("inline_runs", INLINE_RUNS_RANGE),
        ):
            if raw[name]:
                if not raw[name].isdigit() or not low <= int(raw[name]) <= high:
                    raise SettingsError(
                        f"{ENV[name]}={raw[name]!r}: must be an integer from {low} to {high}"
                    )
                values[name] = int(raw[name])
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    def replace(self, **changes: Any) -> Settings:
        """A copy with ``changes`` that are not None (validated again)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


def _parse_lease(raw: str) -> float:
    var = ENV["lease"]
    low, high = LEASE_RANGE
    try:
        value = float(raw)
    except ValueError:
        raise SettingsError(
            f"{var}={raw!r}: not a number; give seconds between {low:g} and {high:g}"
        ) from None
    return _check_lease(value, f"{var}={raw!r}")


def _check_lease(value: float, label: str) -> float:
    low, high = LEASE_RANGE
    if not (math.isfinite(value) and low <= value <= high):
        raise SettingsError(f"{label}: must be seconds between {low:g} and {high:g}")
    return float(value)


def _check_max_age(value: float, label: str) -> float:
    low, high = SUMMARY_MAX_AGE_RANGE
    if not (math.isfinite(value) and low <= value <= high):
        raise SettingsError(f"{label}: must be seconds from {low:g} to {high:g}")
    return float(value)
