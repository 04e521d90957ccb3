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

import contextlib
import copy
import json
import math
import threading
from collections.abc import Callable, Container, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, cast

import numpy as np
import optuna
import sqlalchemy as sa
from optuna import distributions
from optuna.trial import FrozenTrial, TrialState

from tuner import storage as st
from tuner.optuna_adapter import (
    add_to_cache,
    asked_trial,
    backend_of,
    create_scoped_session,
    drop_from_cache,
    models,
    replace_pop_waiting,
    storage_of,
    study_id,
    trial_id,
)


class _NotRunningError(Exception):
    """The trial to finish is not running (finished elsewhere, or gone)."""


def _utc(local: datetime) -> datetime:
    """A naive local time as Optuna stores it: naive UTC (``TrialModel.datetime_start``)."""
    return local.astimezone(UTC).replace(tzinfo=None)


def _upsert_statements(table: sa.Table, key: str, columns: Sequence[str]) -> _Upsert:
    """The statements ``_upsert`` runs on a per-trial table keyed by ``key``."""
    return (
        sa.update(table)
        .where(table.c.trial_id == sa.bindparam("p_tid"), table.c[key] == sa.bindparam("p_key"))
        .values({c: sa.bindparam(f"p_{c}", type_=table.c[c].type) for c in columns}),
        sa.insert(table),
    )


_Upsert = tuple[sa.Update, sa.Insert]


def _upsert(
    conn: sa.Connection,
    update: sa.Update,
    insert: sa.Insert,
    trial_id: int,
    key: str,
    rows: dict[Any, dict[str, Any]],
    existing: Container[Any],
) -> None:
    """Write a trial's rows of one table: update those it has (by ``key``, ``existing``),
    insert the rest."""
    old = [
        {"p_tid": trial_id, "p_key": k, **{f"p_{c}": v for c, v in cols.items()}}
        for k, cols in rows.items()
        if k in existing
    ]
    new = [{"trial_id": trial_id, key: k, **cols} for k, cols in rows.items() if k not in existing]
    if old:
        conn.execute(update, old)
    if new:
        conn.execute(insert, new)


# The statements of ``ask`` and ``tell``, built once. Why: building a statement costs
# SQLAlchemy more than running it (``api.queue`` has the figures); Optuna's ORM path built
# some 15 per trial.
_TRIALS = cast("sa.Table", models.TrialModel.__table__)
_LOCK_STUDY = (
    sa.select(models.StudyModel.__table__.c.study_id)
    .where(models.StudyModel.__table__.c.study_id == sa.bindparam("p_sid"))
    .with_for_update()
)
_NEW_TRIAL = (
    sa.insert(_TRIALS)
    .values(
        number=sa.select(sa.func.coalesce(sa.func.max(_TRIALS.c.number) + 1, 0))
        .where(_TRIALS.c.study_id == sa.bindparam("p_sid"))
        .scalar_subquery(),
        study_id=sa.bindparam("p_sid"),
        state=TrialState.RUNNING,
        datetime_start=sa.bindparam("p_start", type_=_TRIALS.c.datetime_start.type),
    )
    .returning(_TRIALS.c.trial_id, _TRIALS.c.number)
)
_FINISH = (
    sa.update(_TRIALS)
    .where(_TRIALS.c.trial_id == sa.bindparam("p_tid"), _TRIALS.c.state == TrialState.RUNNING)
    .values(
        state=sa.bindparam("p_state", type_=_TRIALS.c.state.type),
        datetime_complete=sa.bindparam("p_done", type_=_TRIALS.c.datetime_complete.type),
    )
)
_STEP_VALUES = cast("sa.Table", models.TrialIntermediateValueModel.__table__)
_OBJECTIVE = cast("sa.Table", models.TrialValueModel.__table__)
#: ``completed_steps``' read: the study's trials above the watermark, with their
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
#: ``_changed``' reads: the study's trials after an id, and the states of given trials.
_NEWER = sa.select(_TRIALS.c.trial_id, _TRIALS.c.state).where(
    _TRIALS.c.study_id == sa.bindparam("p_sid"), _TRIALS.c.trial_id > sa.bindparam("p_greater")
)
_STATES_OF = sa.select(_TRIALS.c.trial_id, _TRIALS.c.state).where(
    _TRIALS.c.trial_id.in_(sa.bindparam("p_ids", expanding=True))
)
_PARAMS = sa.insert(models.TrialParamModel.__table__)
_USER_ATTRS = _upsert_statements(
    cast("sa.Table", models.TrialUserAttributeModel.__table__), "key", ("value_json",)
)
_SYSTEM_ATTRS = _upsert_statements(
    cast("sa.Table", models.TrialSystemAttributeModel.__table__), "key", ("value_json",)
)
_STEPS = _upsert_statements(_STEP_VALUES, "step", ("intermediate_value", "intermediate_value_type"))
_VALUES = sa.insert(_OBJECTIVE)


@dataclass
class _Held:
    """The writes of one held trial, in the order they were made."""

    params: dict[str, tuple[float, distributions.BaseDistribution]] = field(default_factory=dict)
    user_attrs: dict[str, Any] = field(default_factory=dict)
    system_attrs: dict[str, Any] = field(default_factory=dict)
    intermediate: dict[int, float] = field(default_factory=dict)
    #: The trial as it was read when it was held (RUNNING, owned by this process).
    base: FrozenTrial | None = None
    #: The keys of its user and system attributes and its steps in the database when it was
    #: held (Optuna's ``Trial`` changes ``base``'s dicts in place as it writes).
    stored: tuple[frozenset[str], frozenset[str], frozenset[int]] = (
        frozenset(),
        frozenset(),
        frozenset(),
    )
    #: Run in the transaction that finishes the trial (``BatchedRDBStorage.on_finish``).
    on_finish: Callable[[sa.Connection, TrialState], None] | None = None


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
        #: Run in the transaction that creates this thread's next trial (``on_create``).
        self._on_create = threading.local()

    def __getstate__(self) -> dict[Any, Any]:
        state = super().__getstate__()
        state.pop("_held", None)
        state.pop("_held_lock", None)
        state.pop("_states", None)
        state.pop("_recent", None)
        state.pop("_steps", None)
        state.pop("_on_create", None)
        return state

    def __setstate__(self, state: dict[Any, Any]) -> None:
        super().__setstate__(state)
        self._held = {}
        self._held_lock = threading.Lock()
        self._states = {}
        self._recent = {}
        self._steps = {}
        self._on_create = threading.local()

    # -- holding -------------------------------------------------------------------------
    def hold(self, trial_id: int, base: FrozenTrial | None = None) -> None:
        """Keep the trial's writes in memory until its final state is set.

        Reads of a held trial are answered from memory (``base``, the trial as just read by
        the caller, or as read here, with its writes on top): nothing else changes a running
        trial, except the service's reaper finishing it, which the final write notices (it
        re-reads the state, locked)."""
        if base is None or base._trial_id != trial_id or base.state != TrialState.RUNNING:
            base = super().get_trial(trial_id)
        stored = (
            frozenset(base.user_attrs),
            frozenset(base.system_attrs),
            frozenset(base.intermediate_values),
        )
        with self._held_lock:
            self._held.setdefault(trial_id, _Held(base=base, stored=stored))

    # -- the caller's statements in our transactions -------------------------------------
    @contextlib.contextmanager
    def on_create(self, fn: Callable[[sa.Connection, int], None]) -> Iterator[None]:
        """Run ``fn(connection, number)`` in the transaction that creates the next trial this
        thread asks for (not one popped from the enqueued ones: the caller checks).

        Why: the service records which trial a claim runs; in the trial's own transaction it
        is one commit fewer a trial, and no moment in which the trial exists unclaimed."""
        self._on_create.fn = fn
        try:
            yield
        finally:
            self._on_create.fn = None

    def on_finish(self, trial_id: int, fn: Callable[[sa.Connection, TrialState], None]) -> None:
        """Run ``fn(connection, state)`` in the transaction that writes the held trial's final
        state, after its writes; not run when the trial was finished elsewhere (a reaped
        lease) or is not held. Why: the service counts the trial in the same commit."""
        held = self._get_held(trial_id)
        if held is not None:
            held.on_finish = fn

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
        done = datetime.now()  # local, as Optuna's trials carry it (stored as UTC)
        try:
            with self.engine.begin() as conn:
                # The guarded state change first: it takes SQLite's writer lock (and the
                # row's lock on PostgreSQL) and says whether the trial is still running,
                # in one statement; the trial's own writes follow in the same transaction.
                changed = conn.execute(
                    _FINISH, {"p_tid": trial_id, "p_state": state, "p_done": _utc(done)}
                ).rowcount
                if changed != 1:
                    raise _NotRunningError
                _write_held(conn, trial_id, held, values)
                if held.on_finish is not None:
                    held.on_finish(conn, state)
        except _NotRunningError:
            # Finished elsewhere (a reaped lease) or gone: nothing of ours is written. What
            # Optuna raises for each (UpdateFinishedTrialError, KeyError).
            self._drop(trial_id)
            self.check_trial_is_updatable(trial_id, super().get_trial(trial_id).state)
            raise optuna.exceptions.UpdateFinishedTrialError(
                f"Trial#{trial_id} is not running; it cannot be finished."
            ) from None
        except sa.exc.SQLAlchemyError as exc:
            # Optuna's wrapping of a failed commit (the worker retries it as an outage).
            raise optuna.exceptions.StorageInternalError(
                f"finishing trial {trial_id} failed: {exc}"
            ) from exc
        finished = self._merged(held.base) if held.base is not None else None
        self._drop(trial_id)
        if finished is not None:
            finished.state = state
            finished.values = None if values is None else [float(v) for v in values]
            finished.datetime_complete = done
            self._remember(finished, fresh=True)
        return True

    def _create_new_trial(
        self, study_id: int, template_trial: FrozenTrial | None = None
    ) -> FrozenTrial:
        """Optuna's new trial in two prebuilt statements, numbered by the study's largest
        number + 1 instead of a count.

        Why the number: Optuna numbers a new trial by counting the study's trials before it,
        a scan of the study's rows in every ``ask`` (22 ms a trial at 100,000 trials on the
        README's Intel machine, the one per-trial cost that grew with the study);
        ``max(number)`` is one probe of ``tuner.storage.TRIALS_NUMBER_INDEX``. It is the same
        number: trials are created one at a time per study (the study's row is locked on
        PostgreSQL, as Optuna locks it; on SQLite the ``INSERT`` takes the writer lock
        before it reads the maximum), each numbered in the statement that inserts it, so the
        trials before this one are numbered 0 .. k-1 and the count is k. Why the statements:
        Optuna's ORM path cost ~3 ms of Python a trial. A trial made from a template
        (``enqueue_trial``, ``add_trial``: rare) is left to Optuna."""
        if template_trial is not None:
            trial = super()._create_new_trial(study_id, template_trial)
            self._remember(trial)
            return trial
        start = datetime.now()
        try:
            with self.engine.begin() as conn:
                if conn.execute(_LOCK_STUDY, {"p_sid": study_id}).first() is None:
                    raise KeyError(f"No study with study_id {study_id} exists.")
                trial_id, number = conn.execute(
                    _NEW_TRIAL, {"p_sid": study_id, "p_start": _utc(start)}
                ).one()
                hook = getattr(self._on_create, "fn", None)
                if hook is not None:
                    hook(conn, int(number))
        except sa.exc.SQLAlchemyError as exc:
            raise optuna.exceptions.StorageInternalError(
                f"creating a trial of study {study_id} failed: {exc}"
            ) from exc
        trial = FrozenTrial(
            number=int(number),
            state=TrialState.RUNNING,
            value=None,
            values=None,
            datetime_start=start,
            datetime_complete=None,
            params={},
            distributions={},
            user_attrs={},
            system_attrs={},
            intermediate_values={},
            trial_id=int(trial_id),
        )
        self._remember(trial, fresh=True)
        return trial

    def _remember(self, trial: FrozenTrial, *, fresh: bool = False) -> None:
        """Keep a trial this process just wrote; ``fresh``: built here, shared with no one
        (no copy needed: ``get_trial`` hands out copies)."""
        with self._held_lock:
            self._recent[trial._trial_id] = trial if fresh else copy.deepcopy(trial)
            while len(self._recent) > 16:  # a few trials: the ones being asked and told
                self._recent.pop(next(iter(self._recent)))

    # -- reads that never touch the whole study ------------------------------------------
    def waiting_trial_ids(self, study_id: int) -> list[int]:
        """The study's enqueued (WAITING) trials, oldest first. Read with ``completed_steps``:
        a waiting trial is unfinished, so it is above that index's watermark (Optuna's
        ``trials`` table has no index on the state: asking by state scans the study, 29 ms
        at 66,000 trials)."""
        return list(self.completed_steps(study_id).waiting)

    def known_best(self, study_id: int) -> float:
        """The smallest first objective value of the study's completed trials as last read
        here (by ``completed_steps``, which a worker's ``ask`` runs at the start of every
        trial): read once if it never was. May miss a trial another process finished since,
        which is fine for what it is for (whether to keep a trial's trajectory: a spare
        trajectory is harmless), and saves a query per trial (2.2 ms on PostgreSQL)."""
        with self._held_lock:
            index = self._steps.get(study_id)
        return (index if index is not None else self.completed_steps(study_id)).best

    def completed_steps(self, study_id: int) -> _StepIndex:
        """The intermediate values of the study's completed trials, by step, brought up to
        date by reading only the trials above the last id below which all had finished."""
        with self._held_lock:
            index = self._steps.setdefault(study_id, _StepIndex())
        with self.engine.connect() as conn:
            rows = conn.execute(_ABOVE_MARK, {"p_sid": study_id, "mark": index.watermark}).all()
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
        with create_scoped_session(self.scoped_session) as session:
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
        # New dicts, the values shared: they were copied when set (``set_trial_user_attr``),
        # and nothing changes an attribute's value in place (Optuna sets whole values).
        out.user_attrs = {**trial.user_attrs, **held.user_attrs}
        out.system_attrs = {**trial.system_attrs, **held.system_attrs}
        out.intermediate_values = {**trial.intermediate_values, **held.intermediate}
        return out

    def get_trial(self, trial_id: int) -> FrozenTrial:
        held = self._get_held(trial_id)
        if held is not None and held.base is not None:
            return self._merged(held.base)
        with self._held_lock:
            recent = self._recent.get(trial_id)
        if recent is not None:
            return _copied(recent)  # callers change the trials they are given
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
        included = {i for i in included if i <= greater}
        # Two primary-key reads, not one OR (which SQLite answers by scanning the study's
        # rows: 90 ms at 66,000 trials, against 0.3 ms).
        with self.engine.connect() as conn:
            rows = list(conn.execute(_NEWER, {"p_sid": study_id, "p_greater": greater}))
            if included:
                rows += conn.execute(_STATES_OF, {"p_ids": list(included)}).all()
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


def _write_held(
    conn: sa.Connection, trial_id: int, held: _Held, values: Sequence[float] | None
) -> None:
    """A held trial's parameters, attributes, checkpoints and values, in the transaction that
    finishes it (``BatchedRDBStorage.set_trial_state_values``)."""
    if held.params:
        conn.execute(
            _PARAMS,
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
    # What the trial had before it was held (an enqueued trial's attributes) is
    # known from then: nothing else writes a held trial (the reaper's failing it
    # is caught by the guarded state change above).
    user, system, steps = held.stored
    for attrs, (update, insert), before in (
        (held.user_attrs, _USER_ATTRS, user),
        (held.system_attrs, _SYSTEM_ATTRS, system),
    ):
        if attrs:
            # Attributes set before the trial was held (an enqueued trial's) are
            # updated, the rest inserted.
            _upsert(
                conn,
                update,
                insert,
                trial_id,
                "key",
                {k: {"value_json": json.dumps(v)} for k, v in attrs.items()},
                before,
            )
    if held.intermediate:
        stored = models.TrialIntermediateValueModel.intermediate_value_to_stored_repr
        _upsert(
            conn,
            *_STEPS,
            trial_id,
            "step",
            {
                step: dict(
                    zip(
                        ("intermediate_value", "intermediate_value_type"),
                        stored(v),
                        strict=True,
                    )
                )
                for step, v in held.intermediate.items()
            },
            steps,
        )
    if values is not None:
        # Inserted: a running trial has none (Optuna writes values only with a
        # finished state, and the guarded change above saw it running).
        rows = []
        for objective, v in enumerate(values):
            value, kind = models.TrialValueModel.value_to_stored_repr(v)
            rows.append(
                {
                    "trial_id": trial_id,
                    "objective": objective,
                    "value": value,
                    "value_type": kind,
                }
            )
        conn.execute(_VALUES, rows)


def _copied(trial: FrozenTrial) -> FrozenTrial:
    """A copy of ``trial`` whose dicts and values list are its own, their values shared.

    What a caller changes of a trial it is given: Optuna's ``Trial`` sets entries of its
    frozen trial's dicts (a parameter, an attribute); nothing changes a value in place.
    Why not ``deepcopy``: a finished trial's attributes (metrics, weights, a best run's
    trajectory) and 18 distributions made it ~3 ms of each trial, twice (profiled)."""
    out = copy.copy(trial)
    out.params = dict(trial.params)
    out.distributions = dict(trial.distributions)
    out.user_attrs = dict(trial.user_attrs)
    out.system_attrs = dict(trial.system_attrs)
    out.intermediate_values = dict(trial.intermediate_values)
    if trial.values is not None:
        out.values = list(trial.values)
    return out


def _name(state: Any) -> str:
    """A state column's value as a ``TrialState`` name (the enum, or its name as text)."""
    return state.name if isinstance(state, TrialState) else str(state)


def forget(study: optuna.Study, trial: optuna.Trial) -> None:
    """Drop what a held trial kept (it was finished elsewhere: a reaped lease)."""
    backend = backend_of(study)
    if isinstance(backend, BatchedRDBStorage):
        backend._drop(trial_id(trial))


def release(study: optuna.Study, trial_id: int) -> None:
    """Drop a finished trial from Optuna's cache of ``study``, for a process whose sampler
    and pruner never read the study's history (``Tuning.reads_history``: a service worker
    on a ``random`` study). Why: Optuna's cache keeps every trial this process created for
    good, with our attributes (a worker's peak grew from 242 to 309 MB over a 100,000-trial
    study on PostgreSQL, 50,000 of them its own; 241 to 277 MB with this, measured by
    ``benchmarks/study_scale.py``).

    The cache then has holes, so its mark of "every trial up to here has been read" is
    reset: anything that does read the study later (a sampler, ``get_trials``) reads all of
    it again from the database and gets every trial, not a cache with gaps. Only on the
    batched storage, whose median pruner reads its step index instead: on Optuna's own, the
    median pruner ranks the cached trials, and each reset would make that a whole read."""
    if isinstance(backend_of(study), BatchedRDBStorage):
        drop_from_cache(study, trial_id)


def hold(study: optuna.Study, trial: optuna.Trial) -> None:
    """Hold ``trial``'s writes until it finishes, when the study's storage can (the tuner's
    ``open_storage`` and the service's workers make one that can)."""
    backend = backend_of(study)
    if isinstance(backend, BatchedRDBStorage):
        # The trial as ``ask`` read it (Optuna's Trial keeps it): no second read.
        backend.hold(trial_id(trial), asked_trial(trial))


def pop_waiting(study: optuna.Study) -> int | None:
    """``Study._pop_waiting_trial_id`` without reading the study: Optuna's own lists every
    trial (through its cache, which then holds the whole study in memory) to find the
    waiting ones; this asks for the waiting ids (one indexed query) and pops them with the
    guarded ``UPDATE`` of ``BatchedRDBStorage._pop``."""
    backend = backend_of(study)
    assert isinstance(backend, BatchedRDBStorage)
    for tid in backend.waiting_trial_ids(study_id(study)):
        try:
            if storage_of(study).set_trial_state_values(tid, state=TrialState.RUNNING):
                # Optuna's cache looks a running trial's study up by id on every write.
                add_to_cache(study, backend.get_trial(tid))
                return tid
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
    return None


def use_light_reads(study: optuna.Study) -> None:
    """Make ``study.ask`` pop enqueued trials by ``pop_waiting`` when its storage is batched
    (the workers' and ``tune``'s). Why an instance attribute: Optuna builds the study; its
    pop is a private method that this replaces for this object only."""
    backend = backend_of(study)
    if isinstance(backend, BatchedRDBStorage):
        replace_pop_waiting(study, lambda: pop_waiting(study))
