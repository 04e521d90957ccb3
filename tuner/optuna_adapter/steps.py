"""The completed trials' intermediate values by step, kept up to date by reading only the
trials that may have changed: what the pruners of ``pruners`` rank a running trial against,
without reading the study (``batched.BatchedRDBStorage.completed_steps``)."""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sqlalchemy as sa
from optuna.trial import TrialState

from tuner.optuna_adapter import models
from tuner.optuna_adapter.held import OBJECTIVE as _OBJECTIVE
from tuner.optuna_adapter.held import STEP_VALUES as _STEP_VALUES
from tuner.optuna_adapter.held import TRIALS as _TRIALS

#: ``read_steps``': the study's trials above the watermark, with their
#: intermediate values and first objective value.
_ABOVE_MARK = (
    sa.select(
        _TRIALS.c.trial_id,
        _TRIALS.c.state,
        _STEP_VALUES.c.step,
        _STEP_VALUES.c.intermediate_value,
        _STEP_VALUES.c.intermediate_value_type,
        _OBJECTIVE.c.value,
        _OBJECTIVE.c.value_type,
    )
    .select_from(
        _TRIALS.outerjoin(_STEP_VALUES, _STEP_VALUES.c.trial_id == _TRIALS.c.trial_id).outerjoin(
            _OBJECTIVE,
            sa.and_(_OBJECTIVE.c.trial_id == _TRIALS.c.trial_id, _OBJECTIVE.c.objective == 0),
        )
    )
    .where(
        _TRIALS.c.study_id == sa.bindparam("p_sid"),
        # The watermark written into the statement: psycopg prepares a statement run 5
        # times, and PostgreSQL's generic plan for ``trial_id > $2`` (a third of the table,
        # it guesses) merge-joins every trial's value, 47 ms at 100,000 trials against
        # 0.2 ms planned for the value (measured).
        _TRIALS.c.trial_id > sa.bindparam("mark", type_=sa.Integer, literal_execute=True),
    )
    .order_by(_TRIALS.c.trial_id)
)


@dataclass
class StepIndex:
    """The completed trials' intermediate values by step, kept up to date incrementally.

    ``watermark``: every trial with an id at or below it had finished when last read, so a
    read needs only the trials above it (the running ones and those finished since)."""

    watermark: int = -1
    n_complete: int = 0
    #: The smallest first objective value among the completed trials.
    best: float = math.inf
    #: The waiting trials among those read last (all of them: they are above the watermark).
    waiting: list[int] = field(default_factory=list)
    by_step: dict[int, list[float]] = field(default_factory=dict)
    seen: set[int] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def update(self, rows: Sequence[Any]) -> None:
        """Fold in a read of the trials above the watermark (one row per trial and step)."""
        with self.lock:
            unfinished: list[int] = []
            waiting: list[int] = []
            fresh: set[int] = set()
            last = self.watermark
            for tid, state, step, value, kind, first, first_kind in rows:
                last = max(last, tid)
                name = state_name(state)
                if name in ("RUNNING", "WAITING"):
                    unfinished.append(tid)
                    if name == "WAITING" and tid not in waiting:
                        waiting.append(tid)
                    continue
                if name != "COMPLETE" or (tid in self.seen and tid not in fresh):
                    continue  # pruned or failed, or counted by an earlier read
                if tid not in self.seen:
                    self.seen.add(tid)
                    fresh.add(tid)
                    self.n_complete += 1
                    if first is not None:
                        v0 = models.TrialValueModel.stored_repr_to_value(first, first_kind)
                        self.best = min(self.best, float(v0))
                if step is not None:
                    v = models.TrialIntermediateValueModel.stored_repr_to_intermediate_value(
                        value, kind
                    )
                    self.by_step.setdefault(int(step), []).append(float(v))
            # A trial's rows all come in the read that first sees it finished: ``seen`` marks
            # it so that a later read above an older unfinished trial does not add it twice.
            self.waiting = waiting
            self.watermark = min(unfinished) - 1 if unfinished else last
            self.seen = {t for t in self.seen if t > self.watermark}

    def values(self, step: int) -> np.ndarray:
        with self.lock:
            return np.array(self.by_step.get(step, ()), dtype=float)


def read_steps(engine: sa.Engine, study_id: int, index: StepIndex) -> StepIndex:
    """``index`` brought up to date: only the study's trials above its watermark are read."""
    with engine.connect() as conn:
        rows = conn.execute(_ABOVE_MARK, {"p_sid": study_id, "mark": index.watermark}).all()
    index.update(rows)
    return index


def state_name(state: Any) -> str:
    """A state column's value as a ``TrialState`` name (the enum, or its name as text)."""
    return state.name if isinstance(state, TrialState) else str(state)
