"""Optuna's pruners over the batched storage's step index: the same decisions as Optuna's,
from the trials finished since the last decision rather than from every trial of the study.

One idea of the adapter (``tuner.optuna_adapter``): the storage (``batched``) keeps an
incremental index of the completed trials' intermediate values by step; these pruners read
it, and Optuna's own pruners' private helpers and attributes (the percentile functions,
the warm-up and interval settings), which is why they live here.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import optuna
from optuna.trial import FrozenTrial

from tuner.optuna_adapter import percentile, study_id
from tuner.optuna_adapter.batched import batched_of


class MedianPruner(optuna.pruners.MedianPruner):
    """Optuna's ``MedianPruner``, deciding from the storage's incremental step index when
    the study's storage is batched (``BatchedRDBStorage.completed_steps``), so that a
    pruning decision reads only the trials finished since the last one, not every completed
    trial of the study (Optuna's reads and sorts them all at each report). The same
    decisions (tested against Optuna's on the same trials)."""

    def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
        backend = batched_of(study)
        if backend is None or len(study.directions) != 1:
            return super().prune(study, trial)
        index = backend.completed_steps(study_id(study))
        if index.n_complete == 0 or index.n_complete < self._n_startup_trials:
            return False
        step = trial.last_step
        if step is None or step < self._n_warmup_steps:
            return False
        if not percentile._is_first_in_interval_step(
            step, trial.intermediate_values.keys(), self._n_warmup_steps, self._interval_steps
        ):
            return False
        direction = study.direction
        best = percentile._get_best_intermediate_result_over_steps(trial, direction)
        if math.isnan(best):
            return True
        values = index.values(step)
        if len(values) < self._n_min_trials or np.isnan(values).all():
            return False
        maximize = direction == optuna.study.StudyDirection.MAXIMIZE
        p = float(
            np.nanpercentile(values, 100 - self._percentile if maximize else self._percentile)
        )
        return best < p if maximize else best > p


class _BestUncopied:
    """What Optuna's ``WilcoxonPruner`` reads of a study (its best trial and direction),
    with the best trial as the storage holds it rather than deep-copied."""

    def __init__(self, study: optuna.Study) -> None:
        self._study = study

    @property
    def best_trial(self) -> FrozenTrial:
        # ValueError before any trial completed, as ``Study.best_trial`` raises.
        return self._study._get_best_trial(deepcopy=False)

    @property
    def direction(self) -> optuna.study.StudyDirection:
        return self._study.direction


class WilcoxonPruner(optuna.pruners.WilcoxonPruner):
    """Optuna's ``WilcoxonPruner``, reading the study's best trial without the deep copy that
    ``Study.best_trial`` makes at every report. Why: a robust study's best trial carries its
    trajectory, metrics and per-condition figures, and copying it at each of a trial's
    reports was 7.5 % of a 60-trial robust study's time on ``spiral-path-nav`` (5.5 of
    73 s, profiled). The pruner only reads the trial, so the decisions are Optuna's (tested
    against it on the same trials)."""

    def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
        return super().prune(cast(optuna.Study, _BestUncopied(study)), trial)
