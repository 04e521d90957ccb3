"""An Optuna storage that writes a running trial's parameters and attributes once, and reads
only the trials that changed: composed around Optuna's ``RDBStorage``, not a subclass of it.

``BatchedRDBStorage`` is a ``BaseStorage`` (Optuna's public storage interface) that wraps an
``RDBStorage`` as Optuna's own cache wraps one, and is made of four parts, each its own module:

- ``held``: batched writes. The writes of the trials a process holds (``hold``) are kept in
  memory and committed with the trial's final state in one transaction; reads of a held trial
  (its own pruner, ``trial.user_attrs``) see them. 50-60 ms a trial saved on SQLite.
- ``cache``: incremental reads. A study's trials are read once per process; a refresh reads
  only the trials that are new or changed state. It stands in for Optuna's cache, which wraps
  only an ``RDBStorage`` and reads it through private methods: a storage composed around one
  is not wrapped by Optuna, so it keeps its own.
- the guarded pop here (``_pop``): an enqueued trial taken by one ``UPDATE ... WHERE state =
  'WAITING'``, so that two processes never pop the same trial on SQLite.
- ``steps``: the completed trials' intermediate values by step, which the pruners of
  ``pruners`` rank against without reading the study.

Every method it overrides is a public method of ``BaseStorage``; it calls the backend's public
methods only, and reads and writes Optuna's tables with statements of its own (Optuna's table
models are the private names it reaches, through ``tuner.optuna_adapter``). Other processes
see a held trial's parameters and attributes only once it finishes, which is what they need:
pruners and samplers compare finished trials, and the service's pages show a running trial's
state. A worker that dies loses what it held, and its trial is recorded failed ("worker
lost") by the reaper.
"""

from __future__ import annotations

import contextlib
import copy
import threading
from collections.abc import Callable, Container, Iterator, Sequence
from datetime import UTC, datetime
from typing import Any

import optuna
import sqlalchemy as sa
from optuna import distributions
from optuna.study import StudyDirection
from optuna.study._frozen import FrozenStudy
from optuna.trial import FrozenTrial, TrialState

from tuner.optuna_adapter import (
    asked_trial,
    models,
    replace_pop_waiting,
    storage_of,
    study_id,
    trial_id,
)
from tuner.optuna_adapter.cache import TrialCache
from tuner.optuna_adapter.held import FINISH, TRIALS, Held, write_held
from tuner.optuna_adapter.steps import StepIndex, read_steps


class _NotRunningError(Exception):
    """The trial to finish is not running (finished elsewhere, or gone)."""


def _utc(local: datetime) -> datetime:
    """A naive local time as Optuna stores it: naive UTC (``TrialModel.datetime_start``)."""
    return local.astimezone(UTC).replace(tzinfo=None)


# The statements of ``ask`` and ``tell``, built once. Why: building a statement costs
# SQLAlchemy more than running it (``api.queue`` has the figures); Optuna's ORM path built
# some 15 per trial.
_LOCK_STUDY = (
    sa.select(models.StudyModel.__table__.c.study_id)
    .where(models.StudyModel.__table__.c.study_id == sa.bindparam("p_sid"))
    .with_for_update()
)
_NEW_TRIAL = (
    sa.insert(TRIALS)
    .values(
        number=sa.select(sa.func.coalesce(sa.func.max(TRIALS.c.number) + 1, 0))
        .where(TRIALS.c.study_id == sa.bindparam("p_sid"))
        .scalar_subquery(),
        study_id=sa.bindparam("p_sid"),
        state=TrialState.RUNNING,
        datetime_start=sa.bindparam("p_start", type_=TRIALS.c.datetime_start.type),
    )
    .returning(TRIALS.c.trial_id, TRIALS.c.number)
)
_POP = (
    sa.update(TRIALS)
    .where(TRIALS.c.trial_id == sa.bindparam("p_tid"), TRIALS.c.state == TrialState.WAITING)
    .values(
        state=TrialState.RUNNING,
        datetime_start=sa.bindparam("p_start", type_=TRIALS.c.datetime_start.type),
    )
)


class BatchedRDBStorage(optuna.storages.BaseStorage):
    """An ``RDBStorage`` (``backend``) whose held trials are written in one transaction when
    they finish, read incrementally. Made as ``RDBStorage`` is (``url``, ``engine_kwargs``,
    ...), or around one (``backend=``)."""

    def __init__(
        self, *args: Any, backend: optuna.storages.RDBStorage | None = None, **kwargs: Any
    ) -> None:
        self.backend = (
            backend if backend is not None else optuna.storages.RDBStorage(*args, **kwargs)
        )
        self._init_state()

    def _init_state(self) -> None:
        self._held: dict[int, Held] = {}
        self._held_lock = threading.Lock()
        self._cache = TrialCache()
        #: Trials this process just created (running) or finished, as it wrote them: Optuna
        #: reads each back at once (``Trial.__init__``, the end of ``tell``); only this
        #: process writes a trial it runs, and a finished trial never changes.
        self._recent: dict[int, FrozenTrial] = {}
        #: Per study, the completed trials' intermediate values (``completed_steps``).
        self._steps: dict[int, StepIndex] = {}
        #: Run in the transaction that creates this thread's next trial (``on_create``).
        self._on_create = threading.local()

    def __getstate__(self) -> dict[str, Any]:
        return {"backend": self.backend}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.backend = state["backend"]
        self._init_state()

    @property
    def engine(self) -> sa.Engine:
        """The backend's engine (the tables ``tuner.storage`` reads)."""
        return self.backend.engine

    # -- studies: the backend's, names and directions kept (they never change) -----------
    def create_new_study(
        self, directions: Sequence[StudyDirection], study_name: str | None = None
    ) -> int:
        sid = self.backend.create_new_study(directions, study_name)
        s = self._cache.study(sid)
        s.directions, s.name = list(directions), self.backend.get_study_name_from_id(sid)
        return sid

    def delete_study(self, study_id: int) -> None:
        self.backend.delete_study(study_id)
        self._cache.drop(study_id)
        self._steps.pop(study_id, None)

    def set_study_user_attr(self, study_id: int, key: str, value: Any) -> None:
        self.backend.set_study_user_attr(study_id, key, value)

    def set_study_system_attr(self, study_id: int, key: str, value: Any) -> None:
        self.backend.set_study_system_attr(study_id, key, value)

    def get_study_id_from_name(self, study_name: str) -> int:
        return self.backend.get_study_id_from_name(study_name)

    def get_study_name_from_id(self, study_id: int) -> str:
        s = self._cache.study(study_id) if self._cache.known(study_id) else None
        if s is not None and s.name is not None:
            return s.name
        name = self.backend.get_study_name_from_id(study_id)
        self._cache.study(study_id).name = name
        return name

    def get_study_directions(self, study_id: int) -> list[StudyDirection]:
        s = self._cache.study(study_id) if self._cache.known(study_id) else None
        if s is not None and s.directions is not None:
            return list(s.directions)
        directions = self.backend.get_study_directions(study_id)
        self._cache.study(study_id).directions = list(directions)
        return list(directions)

    def get_study_user_attrs(self, study_id: int) -> dict[str, Any]:
        return self.backend.get_study_user_attrs(study_id)

    def get_study_system_attrs(self, study_id: int) -> dict[str, Any]:
        return self.backend.get_study_system_attrs(study_id)

    def get_all_studies(self) -> list[FrozenStudy]:
        return self.backend.get_all_studies()

    def remove_session(self) -> None:
        self.backend.remove_session()

    # -- holding -------------------------------------------------------------------------
    def hold(self, trial_id: int, base: FrozenTrial | None = None) -> None:
        """Keep the trial's writes in memory until its final state is set.

        Reads of a held trial are answered from memory (``base``, the trial as just read by
        the caller, or as read here, with its writes on top): nothing else changes a running
        trial, except the service's reaper finishing it, which the final write notices (it
        re-reads the state, locked)."""
        if base is None or base._trial_id != trial_id or base.state != TrialState.RUNNING:
            base = self.backend.get_trial(trial_id)
        stored = (
            frozenset(base.user_attrs),
            frozenset(base.system_attrs),
            frozenset(base.intermediate_values),
        )
        with self._held_lock:
            self._held.setdefault(trial_id, Held(base=base, stored=stored))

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

    def _get_held(self, trial_id: int) -> Held | None:
        with self._held_lock:
            return self._held.get(trial_id)

    # -- writes --------------------------------------------------------------------------
    def set_trial_param(
        self,
        trial_id: int,
        param_name: str,
        param_value_internal: float,
        distribution: distributions.BaseDistribution,
    ) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            self.backend.set_trial_param(trial_id, param_name, param_value_internal, distribution)
            return
        # The study's first distribution of this parameter, as Optuna's cache checks it.
        where = self._cache.where(trial_id)
        known = self._cache.study(where[0]).distributions if where is not None else {}
        previous = known.get(param_name)
        if previous is not None:
            distributions.check_distribution_compatibility(previous, distribution)
        else:
            known[param_name] = distribution
        held.params[param_name] = (param_value_internal, distribution)

    def set_trial_user_attr(self, trial_id: int, key: str, value: Any) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            self.backend.set_trial_user_attr(trial_id, key, value)
        else:
            held.user_attrs[key] = copy.deepcopy(value)

    def set_trial_system_attr(self, trial_id: int, key: str, value: Any) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            self.backend.set_trial_system_attr(trial_id, key, value)
        else:
            held.system_attrs[key] = copy.deepcopy(value)

    def set_trial_intermediate_value(
        self, trial_id: int, step: int, intermediate_value: float
    ) -> None:
        held = self._get_held(trial_id)
        if held is None:
            self._stale(trial_id)
            self.backend.set_trial_intermediate_value(trial_id, step, intermediate_value)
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
            return self.backend.set_trial_state_values(trial_id, state, values)
        done = datetime.now()  # local, as Optuna's trials carry it (stored as UTC)
        try:
            with self.engine.begin() as conn:
                # The guarded state change first: it takes SQLite's writer lock (and the
                # row's lock on PostgreSQL) and says whether the trial is still running,
                # in one statement; the trial's own writes follow in the same transaction.
                changed = conn.execute(
                    FINISH, {"p_tid": trial_id, "p_state": state, "p_done": _utc(done)}
                ).rowcount
                if changed != 1:
                    raise _NotRunningError
                write_held(conn, trial_id, held, values)
                if held.on_finish is not None:
                    held.on_finish(conn, state)
        except _NotRunningError:
            # Finished elsewhere (a reaped lease) or gone: nothing of ours is written. What
            # Optuna raises for each (UpdateFinishedTrialError, KeyError).
            self._drop(trial_id)
            self.check_trial_is_updatable(trial_id, self.backend.get_trial(trial_id).state)
            raise optuna.exceptions.UpdateFinishedTrialError(
                f"Trial#{trial_id} is not running; it cannot be finished."
            ) from None
        except sa.exc.SQLAlchemyError as exc:
            # Optuna's wrapping of a failed commit (the worker retries it as an outage).
            raise optuna.exceptions.StorageInternalError(
                f"finishing trial {trial_id} failed: {exc}"
            ) from exc
        finished = held.merged(held.base) if held.base is not None else None
        self._drop(trial_id)
        if finished is not None:
            finished.state = state
            finished.values = None if values is None else [float(v) for v in values]
            finished.datetime_complete = done
            self._remember(finished, fresh=True)
            # The cache has it as written: a refresh need not read it back.
            where = self._cache.where(trial_id)
            if where is not None:
                self._cache.add(where[0], [_copied(finished)])
        return True

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        """A new trial in two prebuilt statements, numbered by the study's largest number + 1
        instead of a count.

        Why the number: Optuna numbers a new trial by counting the study's trials before it,
        a scan of the study's rows in every ``ask`` (22 ms a trial at 100,000 trials on the
        README's Intel machine, the one per-trial cost that grew with the study);
        ``max(number)`` is one probe of ``tuner.storage.TRIALS_NUMBER_INDEX``. It is the same
        number: trials are created one at a time per study (the study's row is locked on
        PostgreSQL, as Optuna locks it; on SQLite the ``INSERT`` takes the writer lock
        before it reads the maximum), each numbered in the statement that inserts it, so the
        trials before this one are numbered 0 .. k-1 and the count is k. Why the statements:
        Optuna's ORM path cost ~3 ms of Python a trial. A trial made from a template
        (``enqueue_trial``, ``add_trial``: rare) is left to the backend."""
        if template_trial is not None:
            tid = self.backend.create_new_trial(study_id, template_trial)
            trial = self.backend.get_trial(tid)
            self._remember(trial)
            self._cache.add(study_id, [trial])
            return tid
        start = datetime.now()
        try:
            with self.engine.begin() as conn:
                if conn.execute(_LOCK_STUDY, {"p_sid": study_id}).first() is None:
                    raise KeyError(f"No study with study_id {study_id} exists.")
                tid, number = conn.execute(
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
            trial_id=int(tid),
        )
        self._remember(trial, fresh=True)
        self._cache.add(study_id, [_copied(trial)])
        return int(tid)

    def _remember(self, trial: FrozenTrial, *, fresh: bool = False) -> None:
        """Keep a trial this process just wrote; ``fresh``: built here, shared with no one
        (no copy needed: ``get_trial`` hands out copies)."""
        with self._held_lock:
            self._recent[trial._trial_id] = trial if fresh else copy.deepcopy(trial)
            while len(self._recent) > 16:  # a few trials: the ones being asked and told
                self._recent.pop(next(iter(self._recent)))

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
        with self.engine.begin() as conn:
            changed = conn.execute(_POP, {"p_tid": trial_id, "p_start": datetime.now()}).rowcount
        if changed == 1:
            return True
        # Not waiting any more: finished (Optuna raises, as its own pop expects) or running.
        self.check_trial_is_updatable(trial_id, self.get_trial(trial_id).state)
        return False

    def _drop(self, trial_id: int) -> None:
        with self._held_lock:
            self._held.pop(trial_id, None)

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

    def completed_steps(self, study_id: int) -> StepIndex:
        """The intermediate values of the study's completed trials, by step, brought up to
        date by reading only the trials above the last id below which all had finished."""
        with self._held_lock:
            index = self._steps.setdefault(study_id, StepIndex())
        return read_steps(self.engine, study_id, index)

    # -- reads ---------------------------------------------------------------------------
    def get_trial(self, trial_id: int) -> FrozenTrial:
        held = self._get_held(trial_id)
        if held is not None and held.base is not None:
            return held.merged(held.base)
        with self._held_lock:
            recent = self._recent.get(trial_id)
        if recent is not None:
            return _copied(recent)  # callers change the trials they are given
        finished = self._cache.finished(trial_id)
        if finished is not None:
            return _copied(finished)
        return self.backend.get_trial(trial_id)

    def get_all_trials(
        self,
        study_id: int,
        deepcopy: bool = True,
        states: Container[TrialState] | None = None,
    ) -> list[FrozenTrial]:
        self._cache.refresh(self.backend, study_id)
        trials = self._cache.trials(study_id, states)
        with self._held_lock:
            held = {tid: h for tid, h in self._held.items() if h.base is not None}
        if held:  # this process's running trials with what they hold
            trials = [held[t._trial_id].merged(t) if t._trial_id in held else t for t in trials]
        return copy.deepcopy(trials) if deepcopy else trials

    def get_trial_id_from_study_id_trial_number(self, study_id: int, trial_number: int) -> int:
        tid = self._cache.trial_id(study_id, trial_number)
        if tid is not None:
            return tid
        return self.backend.get_trial_id_from_study_id_trial_number(study_id, trial_number)

    def get_best_trial(self, study_id: int) -> FrozenTrial:
        """The completed trial of the best value, kept by the cache as it reads trials (no
        query but the refresh's; Optuna's orders the study's values in SQL, then reads the
        trial in full)."""
        directions = self.get_study_directions(study_id)
        if len(directions) > 1:
            raise RuntimeError("Best trial can be obtained only for single-objective optimization.")
        self._cache.refresh(self.backend, study_id)
        best = self._cache.best(study_id, directions[0] == StudyDirection.MAXIMIZE)
        if best is None:
            raise ValueError("No trials are completed yet.")
        return best

    def get_trial_param(self, trial_id: int, param_name: str) -> float:
        held = self._get_held(trial_id)
        if held is not None and param_name in held.params:
            return held.params[param_name][0]
        return self.backend.get_trial_param(trial_id, param_name)

    # -- memory --------------------------------------------------------------------------
    def forget_trial(self, trial_id: int) -> None:
        """Drop a finished trial from this process's cache (``release``)."""
        self._cache.forget(trial_id)

    def cache_trial(self, study_id: int, trial: FrozenTrial) -> None:
        """Put a trial this process popped into its cache (``pop_waiting``)."""
        self._cache.add(study_id, [_copied(trial)])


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


def forget(study: optuna.Study, trial: optuna.Trial) -> None:
    """Drop what a held trial kept (it was finished elsewhere: a reaped lease)."""
    batched = batched_of(study)
    if batched is not None:
        batched._drop(trial_id(trial))


def batched_of(study: optuna.Study | optuna.storages.BaseStorage) -> BatchedRDBStorage | None:
    """The study's storage (or the storage) when it is a ``BatchedRDBStorage``, else None."""
    storage = storage_of(study) if isinstance(study, optuna.Study) else study
    return storage if isinstance(storage, BatchedRDBStorage) else None


def release(study: optuna.Study, trial_id: int) -> None:
    """Drop a finished trial from the batched storage's cache of ``study``, for a process whose
    sampler and pruner never read the study's history (``Tuning.reads_history``: a service
    worker on a ``random`` study). Why: a cache keeps every trial this process created for
    good, with our attributes (a worker's peak grew from 242 to 309 MB over a 100,000-trial
    study on PostgreSQL, 50,000 of them its own; 241 to 277 MB with this, measured by
    ``benchmarks/study_scale.py``).

    The cache then has holes, so its mark of "every trial up to here has been read" is
    reset: anything that does read the study later (a sampler, ``get_trials``) reads all of
    it again from the database and gets every trial, not a cache with gaps. Only on the
    batched storage, whose median pruner reads its step index instead: on Optuna's own, the
    median pruner ranks the cached trials, and each reset would make that a whole read."""
    batched = batched_of(study)
    if batched is not None:
        batched.forget_trial(trial_id)


def hold(study: optuna.Study, trial: optuna.Trial) -> None:
    """Hold ``trial``'s writes until it finishes, when the study's storage can (the tuner's
    ``open_storage`` and the service's workers make one that can)."""
    batched = batched_of(study)
    if batched is not None:
        # The trial as ``ask`` read it (Optuna's Trial keeps it): no second read.
        batched.hold(trial_id(trial), asked_trial(trial))


def pop_waiting(study: optuna.Study) -> int | None:
    """``Study._pop_waiting_trial_id`` without reading the study: Optuna's own lists every
    trial to find the waiting ones; this asks for the waiting ids (one indexed query) and
    pops them with the guarded ``UPDATE`` of ``BatchedRDBStorage._pop``."""
    batched = batched_of(study)
    assert batched is not None
    sid = study_id(study)
    for tid in batched.waiting_trial_ids(sid):
        try:
            if batched.set_trial_state_values(tid, state=TrialState.RUNNING):
                batched.cache_trial(sid, batched.get_trial(tid))
                return tid
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
    return None


def use_light_reads(study: optuna.Study) -> None:
    """Make ``study.ask`` pop enqueued trials by ``pop_waiting`` when its storage is batched
    (the workers' and ``tune``'s). Why an instance attribute: Optuna builds the study; its
    pop is a private method that this replaces for this object only."""
    if batched_of(study) is not None:
        replace_pop_waiting(study, lambda: pop_waiting(study))
