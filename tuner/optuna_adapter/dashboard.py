"""optuna-dashboard's private parts that the service reaches, in one place, on the releases
they were checked against.

The service mounts optuna-dashboard's WSGI app beside its own pages (``api.web``). The app
keeps every trial of every study it has shown in a per-process cache, private to the package
(``optuna_dashboard._inmemory_cache.InMemoryCache``), which a 100,000-trial study would keep
for the process's life; the service drops large studies from it after each request. That
cache's attributes are not a public API, so they are named here only, and the installed
release must be one of ``CHECKED_DASHBOARD`` (also the bound on ``optuna-dashboard`` in
``pyproject.toml``; ``tests/tuner/test_optuna_adapter.py`` checks both).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from tuner.optuna_adapter import check_release

#: The optuna-dashboard releases (major.minor) whose private cache this was checked against.
CHECKED_DASHBOARD = ("0.21",)


def check_dashboard_version(installed: str | None = None) -> None:
    """Raise ``UncheckedOptunaError`` unless optuna-dashboard ``installed`` (default: the
    installed one's) is one of ``CHECKED_DASHBOARD``; the message says what to do."""
    if installed is None:
        try:
            installed = version("optuna-dashboard")
        except PackageNotFoundError:
            return  # not installed: nothing reaches into it
    check_release("optuna-dashboard", installed, CHECKED_DASHBOARD, __name__, "CHECKED_DASHBOARD")


def dashboard_cache(app: Any) -> Any:
    """The per-process trial cache of optuna-dashboard's WSGI ``app`` (None if it has none)."""
    return getattr(app, "_inmemory_cache", None)


def drop_large_dashboard_studies(cache: Any, keep: int) -> bool:
    """Drop the studies of more than ``keep`` trials from optuna-dashboard's ``cache`` (it
    reads a study again after 10 s anyway); whether any was dropped."""
    trials = getattr(cache, "_trials_cache", None)
    lock = getattr(cache, "_trials_cache_lock", None)
    if not isinstance(trials, dict) or lock is None:
        return False
    dropped = False
    with lock:
        for sid in [k for k, v in trials.items() if len(v) > keep]:
            del trials[sid]
            dropped = True
            getattr(cache, "_trials_last_fetched_at", {}).pop(sid, None)
    return dropped
