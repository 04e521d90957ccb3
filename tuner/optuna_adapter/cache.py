"""Incremental reads: what this process has read of each study's trials, brought up to date by
reading only the trials that are new or changed state (``batched.BatchedRDBStorage``).

Optuna wraps an ``RDBStorage`` in its own cache (``optuna.storages._CachedStorage``), which
reads, on every ``ask`` and every pruner's look, the trials after the last finished one and
every trial it holds as unfinished, each in full (six ORM queries even when nothing changed,
the usual case). This cache asks first, in two primary-key reads, which trials are new or
changed state, and reads only those in full (``tuner.storage.read_trials``). Finished trials
never change, so a study's history is read once per process.
"""

from __future__ import annotations

import threading
from collections.abc import Container
from dataclasses import dataclass, field

import optuna
import sqlalchemy as sa
from optuna.distributions import BaseDistribution
from optuna.study import StudyDirection
from optuna.trial import FrozenTrial, TrialState

from tuner import storage as st
from tuner.optuna_adapter import models
from tuner.optuna_adapter.held import TRIALS as _TRIALS
from tuner.optuna_adapter.steps import state_name

#: The study's trials after an id, and the states of given trials: two primary-key reads,
#: not one OR (which SQLite answers by scanning the study's rows: 90 ms at 66,000 trials,
#: against 0.3 ms).
_NEWER = sa.select(_TRIALS.c.trial_id, _TRIALS.c.state).where(
    _TRIALS.c.study_id == sa.bindparam("p_sid"), _TRIALS.c.trial_id > sa.bindparam("p_greater")
)
_STATES_OF = sa.select(_TRIALS.c.trial_id, _TRIALS.c.state).where(
    _TRIALS.c.trial_id.in_(sa.bindparam("p_ids", expanding=True))
)
_STUDY = sa.select(models.StudyModel.__table__.c.study_id).where(
    models.StudyModel.__table__.c.study_id == sa.bindparam("p_sid")
)


@dataclass
class StudyTrials:
    """One study's trials as read here, and what a refresh must look at again."""

    #: By number (what ``get_all_trials`` returns, sorted).
    trials: dict[int, FrozenTrial] = field(default_factory=dict)
    #: Unfinished trials (ids): their state is asked on every refresh.
    unfinished: set[int] = field(default_factory=set)
    #: Every trial with a larger id is read (or its state asked) on a refresh; every finished
    #: trial at or below it is here.
    last_finished: int = -1
    #: The first distribution each parameter was suggested with (checked against a new one
    #: without a query, as Optuna's cache does).
    distributions: dict[str, BaseDistribution] = field(default_factory=dict)
    directions: list[StudyDirection] | None = None
    name: str | None = None
    #: The completed trials of the lowest and highest first value (None: none, or to be
    #: found again after ``forget``).
    lowest: FrozenTrial | None = None
    highest: FrozenTrial | None = None

    def note(self, t: FrozenTrial) -> None:
        """Keep ``lowest`` and ``highest`` with a trial put into the cache."""
        if t.state != TrialState.COMPLETE or not t.values:
            return
        v = t.values[0]
        if self.lowest is None or v < self.lowest.values[0]:
            self.lowest = t
        if self.highest is None or v > self.highest.values[0]:
            self.highest = t


class TrialCache:
    """The studies' trials this process has read, by study (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self._studies: dict[int, StudyTrials] = {}
        #: trial id -> (study id, number)
        self._where: dict[int, tuple[int, int]] = {}

    def study(self, study_id: int) -> StudyTrials:
        """The study's entry (made empty when first asked)."""
        with self.lock:
            return self._studies.setdefault(study_id, StudyTrials())

    def known(self, study_id: int) -> bool:
        """Whether this study was seen here."""
        with self.lock:
            return study_id in self._studies

    def add(self, study_id: int, trials: list[FrozenTrial]) -> None:
        """Put trials into the study's entry (a new trial this process made, a read)."""
        with self.lock:
            s = self.study(study_id)
            for t in trials:
                self._where[t._trial_id] = (study_id, t.number)
                s.trials[t.number] = t
                s.note(t)

    def where(self, trial_id: int) -> tuple[int, int] | None:
        """(study id, number) of a cached trial."""
        with self.lock:
            return self._where.get(trial_id)

    def finished(self, trial_id: int) -> FrozenTrial | None:
        """The cached trial if it is finished (a finished trial never changes), else None."""
        with self.lock:
            where = self._where.get(trial_id)
            if where is None:
                return None
            t = self._studies[where[0]].trials.get(where[1])
            return t if t is not None and t.state.is_finished() else None

    def trial_id(self, study_id: int, number: int) -> int | None:
        """The id of a cached trial by its number."""
        with self.lock:
            s = self._studies.get(study_id)
            t = None if s is None else s.trials.get(number)
            return None if t is None else t._trial_id

    def forget(self, trial_id: int) -> None:
        """Drop a trial, and the mark of "every finished trial up to here is cached", so that
        any later read of the study is whole again (``batched.release``)."""
        with self.lock:
            where = self._where.pop(trial_id, None)
            if where is None:
                return
            s = self._studies.get(where[0])
            if s is not None:
                s.trials.pop(where[1], None)
                s.unfinished.discard(trial_id)
                s.last_finished = -1
                if trial_id in {x._trial_id for x in (s.lowest, s.highest) if x is not None}:
                    s.lowest = s.highest = None
                    for t in s.trials.values():
                        s.note(t)

    def drop(self, study_id: int) -> None:
        """Forget a study (deleted)."""
        with self.lock:
            s = self._studies.pop(study_id, None)
            if s is not None:
                for t in s.trials.values():
                    self._where.pop(t._trial_id, None)

    def refresh(self, rdb: optuna.storages.RDBStorage, study_id: int) -> None:
        """Read the study's trials that are new or changed state since they were read here.

        Raises
        ------
        KeyError
            No such study (as Optuna's storages raise).
        """
        with self.lock:
            first = not self.known(study_id)
            s = self.study(study_id)
            greater, unfinished = s.last_finished, [i for i in s.unfinished if i <= s.last_finished]
        with rdb.engine.connect() as conn:
            if first and conn.execute(_STUDY, {"p_sid": study_id}).first() is None:
                self.drop(study_id)
                raise KeyError(f"No study with study_id {study_id} exists.")
            rows = list(conn.execute(_NEWER, {"p_sid": study_id, "p_greater": greater}))
            if unfinished:
                rows += conn.execute(_STATES_OF, {"p_ids": unfinished}).all()
        states = {int(tid): TrialState[state_name(state)] for tid, state in rows}
        # Read: what was never read here, and an unfinished trial whose state changed (a
        # lookup per row, never a pass over the study: it is read at every ``ask``).
        with self.lock:
            todo = [tid for tid, state in states.items() if self._state(tid) != state]
        read = st.read_trials(rdb, todo) if todo else []
        with self.lock:
            self.add(study_id, read)
            for t in read:
                states[t._trial_id] = t.state  # the state read, if it changed since the ask
            for tid, state in states.items():
                if state.is_finished():
                    s.unfinished.discard(tid)
                    s.last_finished = max(s.last_finished, tid)
                else:
                    s.unfinished.add(tid)

    def _state(self, trial_id: int) -> TrialState | None:
        """The cached trial's state (None: not cached); under the lock."""
        where = self._where.get(trial_id)
        if where is None:
            return None
        t = self._studies[where[0]].trials.get(where[1])
        return None if t is None else t.state

    def best(self, study_id: int, maximize: bool) -> FrozenTrial | None:
        """The cached completed trial of the best first value (after a ``refresh``)."""
        with self.lock:
            s = self.study(study_id)
            return s.highest if maximize else s.lowest

    def trials(
        self, study_id: int, states: Container[TrialState] | None = None
    ) -> list[FrozenTrial]:
        """The study's cached trials in ``states`` (all: None), by number (samplers assume
        that order)."""
        with self.lock:
            s = self.study(study_id)
            ts = s.trials.values()
            picked = ts if states is None else [t for t in ts if t.state in states]
            return sorted(picked, key=lambda t: t.number)
