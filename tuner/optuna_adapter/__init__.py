"""The one place that reaches Optuna's private API, and the versions it was checked against.

sdre-tune reads and writes Optuna's storage faster than Optuna's public API can (one
transaction per trial, reads of only the trials that changed, its tables read directly for
pages of 100,000 trials), and that needs Optuna's private modules and attributes: its RDB
table models, its cache's internals, a study's storage and ids, the search-space transform
its samplers use. Every such use is here or in a module beside it: ``batched`` (the
workers' storage, a ``BaseStorage`` composed around an ``RDBStorage`` of ``held`` writes, the
``cache``'s incremental reads, a guarded pop and the ``steps`` index), ``pruners`` (Optuna's
pruners over that storage's step index) and ``dashboard`` (optuna-dashboard's private
trial cache, on the releases of ``CHECKED_DASHBOARD``); the rest of the project calls the
names below.
``tests/tuner/test_optuna_adapter.py`` checks that no other module reaches a private name,
and that the installed Optuna is one this adapter was checked against (``CHECKED``), which
is also the bound on ``optuna`` in ``pyproject.toml``.
"""

from __future__ import annotations

from collections.abc import Container
from typing import Any

import optuna
from optuna._transform import _SearchSpaceTransform as SearchSpaceTransform
from optuna.pruners import _percentile as percentile
from optuna.storages._cached_storage import _CachedStorage as CachedStorage
from optuna.storages._rdb import models
from optuna.trial import FrozenTrial, TrialState

#: The Optuna releases (major.minor) whose private API this adapter was checked against:
#: the ones CI installs (``requirements/constraints.txt``).
CHECKED = ("5.1",)


class UncheckedOptunaError(RuntimeError):
    """The installed Optuna is not a release this adapter was checked against."""


def check_release(
    package: str, installed: str, checked: tuple[str, ...], module: str, constant: str
) -> None:
    """Raise ``UncheckedOptunaError`` unless release ``installed`` of ``package`` is one of
    ``checked`` (major.minor), the releases ``module``'s private uses were checked against
    (its ``constant``); the message says what to do."""
    if ".".join(installed.split(".")[:2]) not in checked:
        raise UncheckedOptunaError(
            f"{package} {installed} is installed, but {module} was checked against "
            f"{package} {', '.join(checked)} only: install the pinned one "
            "(pip install -c requirements/constraints.txt -e .), or check its uses of the "
            f"package's private API against this release and add it to {constant}"
        )


def check_version(version: str | None = None) -> None:
    """Raise ``UncheckedOptunaError`` unless ``version`` (default: the installed Optuna's) is
    one of ``CHECKED``; the message says what to do."""
    installed = optuna.__version__ if version is None else version
    check_release("Optuna", installed, CHECKED, "tuner.optuna_adapter", "CHECKED")


def storage_of(study: optuna.Study) -> optuna.storages.BaseStorage:
    """The storage a study reads and writes (Optuna's cache, when it made one)."""
    return study._storage


def backend_of(study_or_storage: optuna.Study | optuna.storages.BaseStorage) -> Any:
    """The RDB storage behind Optuna's cache or behind our batched storage (its ``backend``),
    or the storage itself when there is neither: the one whose tables may be read directly
    (what a batched storage holds of a running trial is not in them yet)."""
    storage = (
        study_or_storage._storage
        if isinstance(study_or_storage, optuna.Study)
        else study_or_storage
    )
    inner = getattr(storage, "_backend", None)
    return inner if inner is not None else getattr(storage, "backend", storage)


def study_id(study: optuna.Study) -> int:
    """A study's id in its storage."""
    return study._study_id


def trial_id(trial: optuna.Trial | FrozenTrial) -> int:
    """A trial's id in its storage (unique across studies, unlike its number)."""
    return trial._trial_id


def asked_trial(trial: optuna.Trial) -> FrozenTrial | None:
    """The frozen trial ``study.ask`` read for ``trial`` (Optuna keeps it), if any."""
    return getattr(trial, "_cached_frozen_trial", None)


def cached_trials(
    study: optuna.Study, states: Container[TrialState] | None = None
) -> list[FrozenTrial]:
    """A study's trials through its storage's cache, not copied (what samplers read)."""
    return study._get_trials(deepcopy=False, states=states, use_cache=True)


def replace_pop_waiting(study: optuna.Study, pop: Any) -> None:
    """Make ``study.ask`` take its enqueued trials from ``pop`` (for this study object only)."""
    study._pop_waiting_trial_id = pop  # type: ignore[method-assign]


def drop_large_studies(storage: optuna.storages.BaseStorage, keep: int) -> bool:
    """Drop every study of more than ``keep`` trials from Optuna's cache ``storage`` (it
    reads them again when asked); True if one was dropped."""
    if not isinstance(storage, CachedStorage):
        return False
    with storage._lock:
        big = [k for k, v in storage._studies.items() if len(v.trials) > keep]
        for sid in big:
            del storage._studies[sid]
    return bool(big)


__all__ = [
    "CHECKED",
    "CachedStorage",
    "SearchSpaceTransform",
    "UncheckedOptunaError",
    "asked_trial",
    "backend_of",
    "cached_trials",
    "check_version",
    "drop_large_studies",
    "models",
    "percentile",
    "replace_pop_waiting",
    "storage_of",
    "study_id",
    "trial_id",
]
