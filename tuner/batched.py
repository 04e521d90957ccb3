"""An Optuna RDB storage that writes a running trial's parameters and attributes once.

Optuna writes every ``suggest_*``, ``set_user_attr`` and ``report`` in its own transaction,
and checks each new parameter's distribution against the study's with one more query: on
SQLite with WAL that is about 2.4 ms a write, and an sdre-tune trial makes some 27 of them
(18 weights, 5 to 6 attributes, its checkpoints), 50-60 ms per trial before anything else
(measured: ``README``, the per-trial overhead). ``BatchedRDBStorage`` keeps the writes of the
trials a process holds (``hold``) in memory and commits them with the trial's final state
in one transaction; reads of a held trial (its own pruner, ``trial.user_attrs``) see them.

Other processes see a held trial's parameters and attributes only once it finishes, which
is what they need: pruners and samplers compare finished trials, and the service's pages
show a running trial's state. A worker that dies loses what it held, and its trial is
recorded failed ("worker lost") by the reaper, as before.
"""

from __future__ import annotations

import copy
import json
import math
import threading
from collections.abc import Container, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, cast

import numpy as np
import optuna
import sqlalchemy as sa
from optuna import distributions
from optuna.pruners import _percentile
from optuna.storages._cached_storage import _CachedStorage, _StudyInfo
from optuna.storages._rdb import models
from optuna.storages._rdb.storage import _create_scoped_session
from optuna.trial import FrozenTrial, TrialState

from tuner import storage as st


@dataclass
class _Held:
    """The writes of one held trial, in the order they were made."""

    params: dict[str, tuple[float, distributions.BaseDistribution]] = field(default_factory=dict)
    user_attrs: dict[str, Any] = field(default_factory=dict)
    system_attrs: dict[str, Any] = field(default_factory=dict)
    intermediate: dict[int, float] = field(default_factory=dict)
    #: The trial as it was read when it was held (RUNNING, owned by this process).
    base: FrozenTrial | None = None


@dataclass
class _StepIndex:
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
                name = _name(state)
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


class BatchedRDBStorage(optuna.storages.RDBStorage):
    """``RDBStorage`` whose held trials are written in one transaction when they finish."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._held: dict[int, _Held] = {}
        self._held_lock = threading.Lock()
        #: The state each unfinished trial had when it was last read here (see ``_changed``).
        self._states: dict[int, TrialState] = {}
        #: Trials this process just created (running) or finished, as it wrote them: Optuna
        #: reads each back at once (``Trial.__init__``, the end of ``tell``); only this
        #: process writes a trial it runs, and a finished trial never changes.
        self._recent: dict[int, FrozenTrial] = {}
        #: Per study, the completed trials' intermediate values (``completed_steps``).
        self._steps: dict[int, _StepIndex] = {}

    def __getstate__(self) -> dict[Any, Any]:
        state = super().__getstate__()
        state.pop("_held", None)
        state.pop("_held_lock", None)
        state.pop("_states", None)
        state.pop("_recent", None)
        state.pop("_steps", None)
        return state

    def __setstate__(self, state: dict[Any, Any]) -> None:
        super().__setstate__(state)
        self._held = {}
        self._held_lock = threading.Lock()
        self._states = {}
        self._recent = {}
        self._steps = {}

    # -- holding -------------------------------------------------------------------------
    def hold(self, trial_id: int, base: FrozenTrial | None = None) -> None:
        """Keep the trial's writes in memory until its final state is set.

        Reads of a held trial are answered from memory (``base``, the trial as just read by
        the caller, or as read here, with its writes on top): nothing else changes a running
        trial, except the service's reaper finishing it, which the final write notices (it
        re-reads the state, locked)."""
        if base is None or base._trial_id != trial_id or base.state != TrialState.RUNNING:
            base = super().get_trial(trial_id)
        with self._held_lock:
            self._held.setdefault(trial_id, _Held(base=base))

    def _get_held(self, trial_id: int) -> _Held | None:
        with self._held_lock:
            return self._held.get(trial_id)

    # -- writes --------------------------------------------------------------------------
    def _set_trial_param(
        self,
        trial_id: int,
        param_name: str,
        param_value_internal: float,
        distribution: distributions.BaseDistribution,
        previous_distribution: distributions.BaseDistribution | None,
    ) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            super()._set_trial_param(
                trial_id, param_name, param_value_internal, distribution, previous_distribution
            )
            return
        if previous_distribution is not None:
            distributions.check_distribution_compatibility(previous_distribution, distribution)
        held.params[param_name] = (param_value_internal, distribution)

    def set_trial_user_attr(self, trial_id: int, key: str, value: Any) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            super().set_trial_user_attr(trial_id, key, value)
        else:
            held.user_attrs[key] = copy.deepcopy(value)

    def set_trial_system_attr(self, trial_id: int, key: str, value: Any) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            super().set_trial_system_attr(trial_id, key, value)
        else:
            held.system_attrs[key] = copy.deepcopy(value)

    def set_trial_intermediate_value(
        self, trial_id: int, step: int, intermediate_value: float
    ) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            super().set_trial_intermediate_value(trial_id, step, intermediate_value)
        else:
            held.intermediate[step] = float(intermediate_value)

    def set_trial_state_values(
        self, trial_id: int, state: TrialState, values: Sequence[float] | None = None
    ) -> bool:
        self._stale(trial_id)
        if state == TrialState.RUNNING and values is None:
            return self._pop(trial_id)
        held = self._get_held(trial_id)
        if held is None or not state.is_finished():
            return super().set_trial_state_values(trial_id, state, values)
        try:
            with _create_scoped_session(self.scoped_session) as session:
                # The trial's own writes first, then its state, all in this one transaction.
                trial = models.TrialModel.find_or_raise_by_id(trial_id, session, for_update=True)
                self.check_trial_is_updatable(trial_id, trial.state)
                # Rows added directly: Optuna's per-write helpers look the trial up again
                # for every parameter and attribute (a query each).
                # One executemany per table (Core): the ORM's unit of work costs ~0.1 ms a row.
                if held.params:
                    session.execute(
                        sa.insert(models.TrialParamModel.__table__),
                        [
                            {
                                "trial_id": trial_id,
                                "param_name": name,
                                "param_value": value,
                                "distribution_json": distributions.distribution_to_json(dist),
                            }
                            for name, (value, dist) in held.params.items()
                        ],
                    )
                attr_models: tuple[tuple[Any, dict[str, Any]], ...] = (
                    (models.TrialUserAttributeModel, held.user_attrs),
                    (models.TrialSystemAttributeModel, held.system_attrs),
                )
                for model_cls, attrs in attr_models:
                    if not attrs:
                        continue
                    # Attributes set before the trial was held (an enqueued trial's) are
                    # updated, the rest inserted.
                    existing = {
                        row.key: row
                        for row in session.query(model_cls).filter(model_cls.trial_id == trial_id)
                    }
                    fresh = []
                    for key, v in attrs.items():
                        text = json.dumps(v)
                        if key in existing:
                            existing[key].value_json = text
                        else:
                            fresh.append({"trial_id": trial_id, "key": key, "value_json": text})
                    if fresh:
                        session.execute(sa.insert(model_cls.__table__), fresh)
                if held.intermediate:
                    steps = {
                        row.step: row
                        for row in session.query(models.TrialIntermediateValueModel).filter(
                            models.TrialIntermediateValueModel.trial_id == trial_id
                        )
                    }
                    for step, v in held.intermediate.items():
                        stored, kind = (
                            models.TrialIntermediateValueModel.intermediate_value_to_stored_repr(v)
                        )
                        if step in steps:
                            steps[step].intermediate_value = stored
                            steps[step].intermediate_value_type = kind
                        else:
                            session.add(
                                models.TrialIntermediateValueModel(
                                    trial_id=trial_id,
                                    step=step,
                                    intermediate_value=stored,
                                    intermediate_value_type=kind,
                                )
                            )
                if values is not None:
                    for objective, v in enumerate(values):
                        self._set_trial_value_without_commit(session, trial, objective, v)
                trial.state = state
                trial.datetime_complete = datetime.now()
                finished = self._merged(held.base) if held.base is not None else None
                if finished is not None:
                    finished.state = state
                    finished.values = None if values is None else [float(v) for v in values]
                    finished.datetime_complete = trial.datetime_complete
        except optuna.exceptions.UpdateFinishedTrialError:
            # Someone else finished it (a reaped lease): nothing of ours is written.
            self._drop(trial_id)
            raise
        self._drop(trial_id)
        if finished is not None:
            self._remember(finished)
        return True

    def _create_new_trial(
        self, study_id: int, template_trial: FrozenTrial | None = None
    ) -> FrozenTrial:
        trial = super()._create_new_trial(study_id, template_trial)
        self._remember(trial)
        return trial

    def _get_prepared_new_trial(
        self,
        study_id: int,
        template_trial: FrozenTrial | None,
        session: sa.orm.Session,
    ) -> models.TrialModel:
        """Optuna's new trial, numbered by the study's largest number + 1 instead of a count.

        Why: Optuna numbers a new trial by counting the study's trials before it, a scan of
        the study's rows in every ``ask`` (22 ms a trial at 100,000 trials on the README's
        Intel machine, the one per-trial cost that grew with the study). ``max(number)`` is
        one probe of ``tuner.storage.TRIALS_NUMBER_INDEX``. The same number: Optuna creates
        a study's trials one at a time (it holds the study's row locked, and SQLite's writer
        lock, from the insert to the number), each numbered in the transaction that inserts
        it, so the trials before this one are numbered 0 .. k-1 and the count is k. A trial
        made from a template (``enqueue_trial``, ``add_trial``: rare) is left to Optuna."""
        if template_trial is not None:
            return super()._get_prepared_new_trial(study_id, template_trial, session)
        trial = models.TrialModel(
            study_id=study_id, number=None, state=TrialState.RUNNING, datetime_start=datetime.now()
        )
        session.add(trial)
        session.flush()  # the row exists, unnumbered: ``max`` does not see it
        table = models.TrialModel.__table__
        last = session.execute(
            sa.select(sa.func.max(table.c.number)).where(table.c.study_id == study_id)
        ).scalar()
        trial.number = 0 if last is None else int(last) + 1
        return trial

    def _remember(self, trial: FrozenTrial) -> None:
        with self._held_lock:
            self._recent[trial._trial_id] = copy.deepcopy(trial)
            while len(self._recent) > 16:  # a few trials: the ones being asked and told
                self._recent.pop(next(iter(self._recent)))

    # -- reads that never touch the whole study ------------------------------------------
    def waiting_trial_ids(self, study_id: int) -> list[int]:
        """The study's enqueued (WAITING) trials, oldest first. Read with ``completed_steps``:
        a waiting trial is unfinished, so it is above that index's watermark (Optuna's
        ``trials`` table has no index on the state: asking by state scans the study, 29 ms
        at 66,000 trials)."""
        return list(self.completed_steps(study_id).waiting)

    def completed_steps(self, study_id: int) -> _StepIndex:
        """The intermediate values of the study's completed trials, by step, brought up to
        date by reading only the trials above the last id below which all had finished."""
        with self._held_lock:
            index = self._steps.setdefault(study_id, _StepIndex())
        trials = models.TrialModel.__table__
        values = models.TrialIntermediateValueModel.__table__
        objective = models.TrialValueModel.__table__
        joined = trials.outerjoin(values, values.c.trial_id == trials.c.trial_id).outerjoin(
            objective,
            sa.and_(objective.c.trial_id == trials.c.trial_id, objective.c.objective == 0),
        )
        with _create_scoped_session(self.scoped_session) as session:
            rows = session.execute(
                sa.select(
                    trials.c.trial_id,
                    trials.c.state,
                    values.c.step,
                    values.c.intermediate_value,
                    values.c.intermediate_value_type,
                    objective.c.value,
                    objective.c.value_type,
                )
                .select_from(joined)
                .where(
                    trials.c.study_id == study_id,
                    # The watermark written into the statement: psycopg prepares a statement
                    # run 5 times, and PostgreSQL's generic plan for ``trial_id > $2`` (a
                    # third of the table, it guesses) merge-joins every trial's value, 47 ms
                    # at 100,000 trials against 0.2 ms planned for the value (measured).
                    trials.c.trial_id > sa.bindparam("mark", index.watermark, literal_execute=True),
                )
                .order_by(trials.c.trial_id)
            ).all()
        index.update(rows)
        return index

    def _stale(self, trial_id: int) -> None:
        """A trial is written other than by holding it: what ``_recent`` has of it is stale."""
        with self._held_lock:
            self._recent.pop(trial_id, None)

    def _pop(self, trial_id: int) -> bool:
        """WAITING -> RUNNING (how ``study.ask`` pops an enqueued trial) as one guarded
        ``UPDATE``: True for the one process that made the change.

        Why: Optuna reads the state and then writes it; PostgreSQL locks the row it read, but
        SQLite cannot, so two processes could pop the same trial (the service serialized
        ``ask`` with a file lock for it, which also serialized every worker's sampling). An
        ``UPDATE ... WHERE state = 'WAITING'`` is atomic on both."""
        table = models.TrialModel.__table__
        with _create_scoped_session(self.scoped_session) as session:
            changed = cast(
                "sa.CursorResult[Any]",
                session.execute(
                    sa.update(table)
                    .where(table.c.trial_id == trial_id, table.c.state == TrialState.WAITING)
                    .values(state=TrialState.RUNNING, datetime_start=datetime.now())
                ),
            ).rowcount
        if changed == 1:
            return True
        # Not waiting any more: finished (Optuna raises, as its own pop expects) or running.
        self.check_trial_is_updatable(trial_id, self.get_trial(trial_id).state)
        return False

    def _drop(self, trial_id: int) -> None:
        with self._held_lock:
            self._held.pop(trial_id, None)

    # -- reads ---------------------------------------------------------------------------
    def _merged(self, trial: FrozenTrial) -> FrozenTrial:
        held = self._get_held(trial._trial_id)
        if held is None:
            return trial
        out = copy.copy(trial)
        out.params = {
            **trial.params,
            **{n: d.to_external_repr(v) for n, (v, d) in held.params.items()},
        }
        out.distributions = {**trial.distributions, **{n: d for n, (_, d) in held.params.items()}}
        out.user_attrs = {**trial.user_attrs, **copy.deepcopy(held.user_attrs)}
        out.system_attrs = {**trial.system_attrs, **copy.deepcopy(held.system_attrs)}
        out.intermediate_values = {**trial.intermediate_values, **held.intermediate}
        return out

    def get_trial(self, trial_id: int) -> FrozenTrial:
        held = self._get_held(trial_id)
        if held is not None and held.base is not None:
            return self._merged(held.base)
        with self._held_lock:
            recent = self._recent.get(trial_id)
        if recent is not None:
            return copy.deepcopy(recent)  # callers change the trials they are given
        return self._merged(super().get_trial(trial_id))

    def _get_trials(
        self,
        study_id: int,
        states: Container[TrialState] | None,
        included_trial_ids: set[int],
        trial_id_greater_than: int,
    ) -> list[FrozenTrial]:
        if trial_id_greater_than > -1 and states is None:
            # An incremental read (Optuna's cache asks for the trials after the last finished
            # one, and again for every trial it holds as unfinished): one light query says
            # which of them are new or changed state, and only those are read in full.
            # Why: ``ask`` and the pruner each make such a read, and a full one is six ORM
            # queries even when nothing changed (the usual case for the second).
            changed = self._changed(study_id, included_trial_ids, trial_id_greater_than)
            if changed is None:
                return []
            included_trial_ids = changed
        trials = self._read(study_id, states, included_trial_ids, trial_id_greater_than)
        with self._held_lock:
            for t in trials:
                if t.state.is_finished():
                    self._states.pop(t._trial_id, None)
                else:
                    self._states[t._trial_id] = t.state
        return [self._merged(t) for t in trials]

    def _read(
        self,
        study_id: int,
        states: Container[TrialState] | None,
        included: set[int],
        greater: int,
    ) -> list[FrozenTrial]:
        """Optuna's ``_get_trials`` (the study's trials in ``states`` that are ``included`` or
        newer than ``greater``), read with ``tuner.storage.read_trials``.

        Why: a worker's first read of a study is all of it, and Optuna's ORM read of 20,042
        trials took 30 s on the README's Intel machine against 9 s for ``read_trials``; a
        worker joining a 100,000-trial study waited minutes for its first trial."""
        table = models.TrialModel.__table__
        studies = models.StudyModel.__table__
        included = {i for i in included if i <= greater}
        newer = sa.select(table.c.trial_id, table.c.state).where(table.c.study_id == study_id)
        if greater > -1:
            newer = newer.where(table.c.trial_id > greater)
        with self.engine.connect() as c:
            known = sa.select(studies.c.study_id).where(studies.c.study_id == study_id)
            if c.execute(known).first() is None:
                raise KeyError(f"No study with study_id {study_id} exists.")
            rows = list(c.execute(newer).all())
            if included:
                # Separate from ``newer``: one OR of the two is answered by scanning the study.
                rows += c.execute(
                    sa.select(table.c.trial_id, table.c.state).where(
                        table.c.study_id == study_id, table.c.trial_id.in_(included)
                    )
                ).all()
        ids = [tid for tid, state in rows if states is None or TrialState[_name(state)] in states]
        return st.read_trials(self, ids)

    def _changed(self, study_id: int, included: set[int], greater: int) -> set[int] | None:
        """Of the unfinished trials ``included``, those whose state changed since they were
        last read here; None when that set is empty and no trial is newer than ``greater``."""
        table = models.TrialModel.__table__
        included = {i for i in included if i <= greater}
        # Two primary-key reads, not one OR (which SQLite answers by scanning the study's
        # rows: 90 ms at 66,000 trials, against 0.3 ms).
        with _create_scoped_session(self.scoped_session) as session:
            rows = list(
                session.execute(
                    sa.select(table.c.trial_id, table.c.state).where(
                        table.c.study_id == study_id, table.c.trial_id > greater
                    )
                )
            )
            if included:
                rows += session.execute(
                    sa.select(table.c.trial_id, table.c.state).where(table.c.trial_id.in_(included))
                ).all()
        with self._held_lock:
            # A trial never read here (or an unknown state) is read: only a known, unchanged
            # unfinished trial is skipped.
            changed = {
                tid
                for tid, state in rows
                if tid <= greater and self._states.get(tid) != TrialState[_name(state)]
            }
        if not changed and not any(tid > greater for tid, _ in rows):
            return None
        return changed

    def get_trial_user_attrs(self, trial_id: int) -> dict[str, Any]:
        return self.get_trial(trial_id).user_attrs

    def get_trial_system_attrs(self, trial_id: int) -> dict[str, Any]:
        return self.get_trial(trial_id).system_attrs

    def get_trial_param(self, trial_id: int, param_name: str) -> float:
        held = self._get_held(trial_id)
        if held is not None and param_name in held.params:
            return held.params[param_name][0]
        return super().get_trial_param(trial_id, param_name)


def _name(state: Any) -> str:
    """A state column's value as a ``TrialState`` name (the enum, or its name as text)."""
    return state.name if isinstance(state, TrialState) else str(state)


def forget(study: optuna.Study, trial: optuna.Trial) -> None:
    """Drop what a held trial kept (it was finished elsewhere: a reaped lease)."""
    backend = getattr(study._storage, "_backend", study._storage)
    if isinstance(backend, BatchedRDBStorage):
        backend._drop(trial._trial_id)


def hold(study: optuna.Study, trial: optuna.Trial) -> None:
    """Hold ``trial``'s writes until it finishes, when the study's storage can (the tuner's
    ``open_storage`` and the service's workers make one that can)."""
    backend = getattr(study._storage, "_backend", study._storage)
    if isinstance(backend, BatchedRDBStorage):
        # The trial as ``ask`` read it (Optuna's Trial keeps it): no second read.
        backend.hold(trial._trial_id, getattr(trial, "_cached_frozen_trial", None))


def pop_waiting(study: optuna.Study) -> int | None:
    """``Study._pop_waiting_trial_id`` without reading the study: Optuna's own lists every
    trial (through its cache, which then holds the whole study in memory) to find the
    waiting ones; this asks for the waiting ids (one indexed query) and pops them with the
    guarded ``UPDATE`` of ``BatchedRDBStorage._pop``."""
    backend = getattr(study._storage, "_backend", study._storage)
    assert isinstance(backend, BatchedRDBStorage)
    for trial_id in backend.waiting_trial_ids(study._study_id):
        try:
            if study._storage.set_trial_state_values(trial_id, state=TrialState.RUNNING):
                _register(study, backend.get_trial(trial_id))
                return trial_id
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
    return None


def _register(study: optuna.Study, trial: FrozenTrial) -> None:
    """Tell Optuna's cache of ``study`` about a trial it did not read (it looks a running
    trial's study up by id on every write); what its own pop's read would have done."""
    cache = study._storage
    if not isinstance(cache, _CachedStorage):
        return
    with cache._lock:
        if study._study_id not in cache._studies:
            cache._studies[study._study_id] = _StudyInfo()
        cache._add_trials_to_cache(study._study_id, [trial])


def use_light_reads(study: optuna.Study) -> None:
    """Make ``study.ask`` pop enqueued trials by ``pop_waiting`` when its storage is batched
    (the workers' and ``tune``'s). Why an instance attribute: Optuna builds the study; its
    pop is a private method that this replaces for this object only."""
    backend = getattr(study._storage, "_backend", study._storage)
    if isinstance(backend, BatchedRDBStorage):
        study._pop_waiting_trial_id = lambda: pop_waiting(study)  # type: ignore[method-assign]


class MedianPruner(optuna.pruners.MedianPruner):
    """Optuna's ``MedianPruner``, deciding from the storage's incremental step index when
    the study's storage is batched (``BatchedRDBStorage.completed_steps``), so that a
    pruning decision reads only the trials finished since the last one, not every completed
    trial of the study (Optuna's reads and sorts them all at each report). The same
    decisions (tested against Optuna's on the same trials)."""

    def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
        backend = getattr(study._storage, "_backend", study._storage)
        if not isinstance(backend, BatchedRDBStorage) or len(study.directions) != 1:
            return super().prune(study, trial)
        index = backend.completed_steps(study._study_id)
        if index.n_complete == 0 or index.n_complete < self._n_startup_trials:
            return False
        step = trial.last_step
        if step is None or step < self._n_warmup_steps:
            return False
        if not _percentile._is_first_in_interval_step(
            step, trial.intermediate_values.keys(), self._n_warmup_steps, self._interval_steps
        ):
            return False
        direction = study.direction
        best = _percentile._get_best_intermediate_result_over_steps(trial, direction)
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
