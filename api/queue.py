"""The study queue: submitting, claiming trial slots, leases, counters and cancelling.

Every state change is one guarded ``UPDATE ... WHERE <expected state>`` whose row count says
whether this process won; that is atomic on SQLite (one writer at a time) and on PostgreSQL
(the row is locked and the condition re-checked), so no lock is held across a trial and the
budget stays exact however many workers share a study:

- a worker claims a slot with ``n_claimed = n_claimed + 1 WHERE n_claimed < n_trials``;
- it renews the claim's ``heartbeat_at`` while the trial runs (its lease);
- a claim whose heartbeat is older than the lease is *lost*: any worker marks its Optuna
  trial failed ("worker lost") and gives the slot back (``n_claimed - 1``), so the trial is
  run again by someone else and the study still finishes its budget.
"""

from __future__ import annotations

import datetime as dt
import functools
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NotRequired, TypedDict, Unpack

import optuna
import sqlalchemy as sa
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from api import summaries
from api.db import (
    ACTIVE_STATES,
    CANCELLED,
    CLAIM_ACTIVE,
    CLAIM_DONE,
    CLAIM_LOST,
    COMPLETED,
    FAILED,
    QUEUED,
    RUNNING,
    ClaimRow,
    StudyRow,
    WorkerRow,
    utcnow,
)
from api.specs import spec_of
from tuner import storage as st
from tuner.study import StudySpec, create_study, enqueue_paper, prepare, resolve_starts

log = logging.getLogger("sdre_tune.queue")


class ConflictError(Exception):
    """The request conflicts with the state of what it names (HTTP 409): a study that has
    ended, a trial that has not completed, a name that is taken."""


class NotFoundError(Exception):
    """No such study, trial, or scenario of a study (HTTP 404)."""


@dataclass(frozen=True)
class Claim:
    """A trial slot a worker holds."""

    id: int
    study_id: int
    study_name: str
    spec: dict[str, Any]


def submit(session: Session, storage: optuna.storages.BaseStorage, spec: StudySpec) -> StudyRow:
    """Validate ``spec``, create its Optuna study (paper's gains enqueued) and queue it.

    Raises
    ------
    TunerError
        The spec does not resolve (sampler, space, scenario options).
    ConflictError
        A study of that name exists (in the queue or in the Optuna storage).
    """
    prepared = resolve_starts(spec, storage, prepare(spec))
    if session.scalar(sa.select(StudyRow.id).where(StudyRow.name == spec.name)) is not None:
        raise ConflictError(f"a study named {spec.name!r} exists; choose another name")
    if any(s.study_name == spec.name for s in storage.get_all_studies()):
        raise ConflictError(
            f"the storage already holds an Optuna study named {spec.name!r} (made outside the "
            "service); choose another name"
        )
    # Optuna's study first, committed on its own connection (SQLite has one writer: holding
    # our insert open while Optuna writes would lock us out); ``load_if_exists=False`` makes a
    # concurrent POST of the same name fail here rather than share the study.
    try:
        create_study(spec, storage, prepared, new=True)
    except optuna.exceptions.DuplicatedStudyError:
        raise ConflictError(f"a study named {spec.name!r} exists; choose another name") from None
    now = utcnow()
    row = StudyRow(
        name=spec.name,
        spec=spec.stored(),
        state=QUEUED,
        n_trials=spec.n_trials,
        n_claimed=0,
        n_done=0,
        n_complete=0,
        n_pruned=0,
        n_failed=0,
        n_lost=0,
        created_at=now,
        updated_at=now,
    )
    session.add(row)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise ConflictError(f"a study named {spec.name!r} exists; choose another name") from None
    return row


# -- the worker's statements, built once ------------------------------------------------
# Why: building a statement costs SQLAlchemy more than running it (measured on the README's
# Intel machine: 0.64 ms to build ``finish``'s update of the study row, 0.08 ms to run it
# prebuilt on SQLite), and a trial makes about a dozen. Built once with bound parameters,
# each is compiled once per dialect and then only executed.
_CANDIDATES = (
    sa.select(StudyRow.id, StudyRow.name, StudyRow.spec)
    .where(StudyRow.state.in_(ACTIVE_STATES), StudyRow.n_claimed < StudyRow.n_trials)
    .order_by(StudyRow.id)
    .limit(20)
)


def _take_slot(study: Any) -> sa.Update:
    """The guarded ``UPDATE`` that takes one slot of the study ``study`` selects."""
    return (
        sa.update(StudyRow)
        .where(
            StudyRow.id == study,
            StudyRow.state.in_(ACTIVE_STATES),
            StudyRow.n_claimed < StudyRow.n_trials,
        )
        .values(
            n_claimed=StudyRow.n_claimed + 1,
            state=RUNNING,
            started_at=sa.func.coalesce(
                StudyRow.started_at, sa.bindparam("p_now", type_=StudyRow.started_at.type)
            ),
            updated_at=sa.bindparam("p_now"),
        )
    )


_TAKE_SLOT = _take_slot(sa.bindparam("p_sid"))
# The oldest free study's slot. Not correlated: the subquery reads the table on its own.
_TAKE_OLDEST = _take_slot(
    _CANDIDATES.with_only_columns(StudyRow.id).limit(1).correlate(None).scalar_subquery()
).returning(StudyRow.id, StudyRow.name, StudyRow.spec)
_NEW_CLAIM = (
    sa.insert(ClaimRow)
    .values(
        study_id=sa.bindparam("p_sid"),
        worker=sa.bindparam("p_worker"),
        state=CLAIM_ACTIVE,
        claimed_at=sa.bindparam("p_now"),
        heartbeat_at=sa.bindparam("p_now"),
    )
    .returning(ClaimRow.id)
)
_SET_TRIAL = (
    sa.update(ClaimRow)
    .where(ClaimRow.id == sa.bindparam("p_cid"))
    .values(trial_number=sa.bindparam("p_number"))
)
_CLAIM_DONE = (
    sa.update(ClaimRow)
    .where(ClaimRow.id == sa.bindparam("p_cid"), ClaimRow.state == CLAIM_ACTIVE)
    .values(state=CLAIM_DONE, heartbeat_at=sa.bindparam("p_now"))
)
_STUDY_DONE = (
    sa.update(StudyRow)
    .where(
        StudyRow.id == sa.bindparam("p_sid"),
        StudyRow.state == RUNNING,
        StudyRow.n_done >= StudyRow.n_trials,
    )
    .values(state=COMPLETED, finished_at=sa.bindparam("p_now"))
)


@functools.cache
def _count_trial(state: TrialState, with_value: bool, paper: bool) -> sa.Update:
    """``finish``'s update of the study row for a trial of ``state`` (one of a few shapes)."""
    update: dict[str, Any] = {
        "n_done": StudyRow.n_done + 1,
        "updated_at": sa.bindparam("p_now", type_=StudyRow.updated_at.type),
    }
    if state == TrialState.COMPLETE:
        update["n_complete"] = StudyRow.n_complete + 1
    elif state == TrialState.PRUNED:
        update["n_pruned"] = StudyRow.n_pruned + 1
    else:
        update["n_failed"] = StudyRow.n_failed + 1
    if state == TrialState.COMPLETE and with_value:
        value = sa.bindparam("p_value", type_=sa.Float)
        number = sa.bindparam("p_number", type_=sa.Integer)
        # Every SET expression sees the row's old values, so both CASEs agree.
        better = sa.or_(StudyRow.best_value.is_(None), StudyRow.best_value > value)
        update["best_value"] = sa.case((better, value), else_=StudyRow.best_value)
        update["best_trial"] = sa.case((better, number), else_=StudyRow.best_trial)
        if paper:
            update["paper_value"] = value
    if paper:
        update["paper_trial"] = sa.bindparam("p_number", type_=sa.Integer)
    return (
        sa.update(StudyRow)
        .where(StudyRow.id == sa.bindparam("p_sid"))
        .values(**update)
        # What the summary and the study's completion need, without reading the row again.
        .returning(StudyRow.best_trial, StudyRow.n_done, StudyRow.n_trials, StudyRow.state)
    )


def claim(engine: Engine, worker: str) -> Claim | None:
    """Claim one trial slot of the oldest study that has one free; None when none has."""
    now = utcnow()
    with engine.begin() as conn:
        # The oldest study's slot in one guarded UPDATE (no read before it): the usual case.
        taken = conn.execute(_TAKE_OLDEST, {"p_now": now}).first()
        if taken is not None:
            sid, name, spec = taken
            cid = conn.execute(
                _NEW_CLAIM, {"p_sid": sid, "p_worker": worker, "p_now": now}
            ).scalar_one()
            return Claim(cid, sid, name, spec)
    # None free, or another worker took the last slot between the subquery and the update
    # (PostgreSQL re-checks the row it waited for): the candidates one by one.
    with engine.connect() as conn:
        candidates = conn.execute(_CANDIDATES).all()
    for sid, name, spec in candidates:
        now = utcnow()
        with engine.begin() as conn:
            won = conn.execute(_TAKE_SLOT, {"p_sid": sid, "p_now": now}).rowcount
            if won != 1:
                continue
            cid = conn.execute(
                _NEW_CLAIM, {"p_sid": sid, "p_worker": worker, "p_now": now}
            ).scalar_one()
        return Claim(cid, sid, name, spec)
    return None


def has_active_studies(engine: Engine) -> bool:
    """Whether some study is queued or running (its last trials may still be lost and redone)."""
    with Session(engine) as s:
        return (
            s.scalar(sa.select(StudyRow.id).where(StudyRow.state.in_(ACTIVE_STATES)).limit(1))
            is not None
        )


def set_trial(engine: Engine, claim_id: int, number: int) -> None:
    """Record which Optuna trial a claim is running (for the reaper)."""
    with engine.begin() as conn:
        record_trial(conn, claim_id, number)


def record_trial(conn: Connection, claim_id: int, number: int) -> None:
    """``set_trial`` inside the caller's transaction (the worker's: the one creating the
    trial, ``tuner.optuna_adapter.batched.BatchedRDBStorage.on_create``)."""
    conn.execute(_SET_TRIAL, {"p_cid": claim_id, "p_number": number})


def reset_best(engine: Engine, study_id: int) -> None:
    """Forget a study's best (an adversarial study grew its condition set: the trials that
    flew the smaller one no longer compare; the next trial on the grown set is its best)."""
    with engine.begin() as conn:
        conn.execute(
            sa.update(StudyRow)
            .where(StudyRow.id == study_id)
            .values(best_value=None, best_trial=None, updated_at=utcnow())
        )


class Counted(TypedDict):
    """How a told trial counts (``finish``, ``count``)."""

    #: The trial's state as counted (a failed candidate is ``FAIL`` even when Optuna holds
    #: it as complete).
    state: TrialState
    #: Its objective value(s).
    values: Sequence[float] | None
    number: int
    paper: bool
    weights: NotRequired[Sequence[float] | None]
    #: Whether its value may be the study's best (False: an adversarial study's trial that
    #: flew a smaller set than the study's now).
    comparable: NotRequired[bool]


def finish(engine: Engine, claim: Claim, **how: Unpack[Counted]) -> bool:
    """Count a told trial against the budget and write its summary (``api.summaries``) in
    the same transaction; completes the study at its last trial.

    Returns False when the claim was no longer active (it was reaped as lost: its slot has
    been given back, so this trial must not be counted twice).
    """
    with engine.begin() as conn:
        return count(conn, claim, **how)


def count(conn: Connection, claim: Claim, **how: Unpack[Counted]) -> bool:
    """``finish`` inside the caller's transaction (the worker's: the one that writes the
    trial's final state, ``tuner.optuna_adapter.batched.BatchedRDBStorage.on_finish``)."""
    state, values, number, paper = how["state"], how["values"], how["number"], how["paper"]
    weights = how.get("weights")
    value = float(values[0]) if values is not None and len(values) == 1 else None
    if not how.get("comparable", True):
        value = None  # counted, never the best
    now = utcnow()
    ok = conn.execute(_CLAIM_DONE, {"p_cid": claim.id, "p_now": now}).rowcount
    if ok != 1:
        return False
    # The row's update comes first: on PostgreSQL it locks the study's row, which orders
    # concurrent finishes of one study for the summary's best and front.
    best, n_done, n_trials, study_state = conn.execute(
        _count_trial(state, value is not None, paper),
        {"p_sid": claim.study_id, "p_now": now, "p_value": value, "p_number": number},
    ).one()
    summaries.record(
        conn,
        claim.study_id,
        number,
        counted=summaries.counted_state(state, False),
        values=values if state == TrialState.COMPLETE else None,
        paper=paper,
        weights=weights,
        study=(best, n_done),
    )
    if study_state == RUNNING and n_done >= n_trials:
        conn.execute(_STUDY_DONE, {"p_sid": claim.study_id, "p_now": now})
    return True


def release(engine: Engine, claim: Claim, *, lost: bool = False) -> None:
    """Give a slot back: unused (the worker could not start a trial on it) or ``lost``
    (its trial was recorded as failed for a reason that is not the candidate's)."""
    with engine.begin() as conn:
        ok = conn.execute(
            sa.update(ClaimRow)
            .where(ClaimRow.id == claim.id, ClaimRow.state == CLAIM_ACTIVE)
            .values(state=CLAIM_LOST)
        ).rowcount
        if ok == 1:
            values: dict[str, Any] = {"n_claimed": StudyRow.n_claimed - 1, "updated_at": utcnow()}
            if lost:
                values["n_lost"] = StudyRow.n_lost + 1
            conn.execute(sa.update(StudyRow).where(StudyRow.id == claim.study_id).values(**values))


def fail_study(engine: Engine, study_id: int, message: str) -> None:
    """End a study that cannot run at all (e.g. the paper's gains fail on its scenario)."""
    with engine.begin() as conn:
        conn.execute(
            sa.update(StudyRow)
            .where(StudyRow.id == study_id, StudyRow.state.in_(ACTIVE_STATES))
            .values(state=FAILED, error=message[:2000], finished_at=utcnow(), updated_at=utcnow())
        )


def cancel(engine: Engine, study_id: int) -> None:
    """Cancel a queued or running study; running trials finish, no new ones start.

    Raises
    ------
    NotFoundError
        No such study.
    ConflictError
        The study has already ended.
    """
    with engine.begin() as conn:
        state = conn.scalar(sa.select(StudyRow.state).where(StudyRow.id == study_id))
        if state is None:
            raise NotFoundError(f"no study with id {study_id}")
        now = utcnow()
        ok = conn.execute(
            sa.update(StudyRow)
            .where(StudyRow.id == study_id, StudyRow.state.in_(ACTIVE_STATES))
            .values(state=CANCELLED, finished_at=now, updated_at=now)
        ).rowcount
        if ok != 1:
            raise ConflictError(f"study {study_id} is {state}: it has ended, nothing to cancel")


def register_worker(engine: Engine, worker: str, host: str, pid: int) -> None:
    """Record a starting worker."""
    now = utcnow()
    with engine.begin() as conn:
        conn.execute(sa.delete(WorkerRow).where(WorkerRow.id == worker))
        conn.execute(
            sa.insert(WorkerRow).values(
                id=worker, host=host, pid=pid, started_at=now, heartbeat_at=now, trials_done=0
            )
        )


def heartbeat(engine: Engine, worker: str, trials_done: int | None = None) -> None:
    """Renew the leases of a worker's active claims and its own last-seen time, and record
    how many trials it has run (written here rather than with every trial: one statement
    fewer in each trial's commit)."""
    now = utcnow()
    with engine.begin() as conn:
        conn.execute(
            sa.update(ClaimRow)
            .where(ClaimRow.worker == worker, ClaimRow.state == CLAIM_ACTIVE)
            .values(heartbeat_at=now)
        )
        seen: dict[str, Any] = {"heartbeat_at": now}
        if trials_done is not None:
            seen["trials_done"] = trials_done
        conn.execute(sa.update(WorkerRow).where(WorkerRow.id == worker).values(**seen))


def unregister_worker(engine: Engine, worker: str) -> None:
    """Remove a worker that stops cleanly."""
    with engine.begin() as conn:
        conn.execute(sa.delete(WorkerRow).where(WorkerRow.id == worker))


def reap(engine: Engine, storage: optuna.storages.BaseStorage, lease: float) -> int:
    """Take back the slots of claims whose worker stopped renewing them; returns how many.

    The lost trial is marked failed in Optuna with the reason, so the run history shows it;
    its slot returns to the budget. A lost paper trial is enqueued again, so that every
    study keeps its comparison with the hand tuning.
    """
    cutoff = utcnow() - dt.timedelta(seconds=lease)
    with Session(engine) as s:
        stale = s.execute(
            sa.select(ClaimRow.id, ClaimRow.study_id, ClaimRow.trial_number, StudyRow.name)
            .join(StudyRow, StudyRow.id == ClaimRow.study_id)
            .where(ClaimRow.state == CLAIM_ACTIVE, ClaimRow.heartbeat_at < cutoff)
        ).all()
    n = 0
    for cid, sid, number, name in stale:
        told = _told_trial(storage, name, number)
        # The trial is failed before its slot is taken back: its worker may still tell it
        # meanwhile (a slow worker, not a dead one), and then its result stands and counts.
        if told is None and number is not None:
            told = _fail_lost_trial(engine, storage, name, number, lease)
        if told is not None:
            # The worker told Optuna but did not count (it died, or it is counting now: one
            # of the two guarded counts wins): the trial is done, so count it rather than
            # run its slot again.
            ours = bool(told.user_attrs.get(st.LOST))  # our marks, written before its tell
            if finish(
                engine,
                Claim(cid, sid, name, {}),
                state=TrialState.FAIL if st.is_failure(told) and not ours else told.state,
                values=told.values,
                number=told.number,
                paper=st.is_paper(told),
                weights=summaries.weights_of(told.user_attrs),
            ):
                log.warning(
                    "study %s: claim %s expired after trial %s was told; counted", sid, cid, number
                )
            continue
        with engine.begin() as conn:
            ok = conn.execute(
                sa.update(ClaimRow)
                .where(ClaimRow.id == cid, ClaimRow.state == CLAIM_ACTIVE)
                .values(state=CLAIM_LOST)
            ).rowcount
            if ok != 1:
                continue  # another worker reaped it first
            conn.execute(
                sa.update(StudyRow)
                .where(StudyRow.id == sid)
                .values(
                    n_claimed=StudyRow.n_claimed - 1,
                    n_lost=StudyRow.n_lost + 1,
                    updated_at=utcnow(),
                )
            )
        n += 1
        log.warning("study %s: claim %s expired (trial %s); slot returned", sid, cid, number)
    # Running trials that no active claim knows: a worker died between ask() and recording
    # the trial, or ask() created the trial and then failed (a database outage). Studies
    # touched recently only: an orphan appears while its study is being worked on.
    recent = utcnow() - dt.timedelta(seconds=max(3600.0, 10 * lease))
    with Session(engine) as s:
        studies = s.execute(
            sa.select(StudyRow.id, StudyRow.name).where(StudyRow.updated_at > recent)
        ).all()
    for sid, name in studies:
        _sweep_orphans(engine, storage, sid, name, cutoff, lease)
    return n


def _told_trial(
    storage: optuna.storages.BaseStorage, study_name: str, number: int | None
) -> FrozenTrial | None:
    """The claim's trial if it is finished (told) and was not already marked lost."""
    if number is None:
        return None
    try:
        trial = st.trial_by_number(storage, study_name, number)
    except KeyError:
        return None
    if trial.state.is_finished() and not trial.user_attrs.get(st.LOST):
        return trial
    return None


def _sweep_orphans(
    engine: Engine,
    storage: optuna.storages.BaseStorage,
    study_id: int,
    study_name: str,
    cutoff: dt.datetime,
    lease: float,
) -> None:
    """Fail running trials no active claim knows (a worker died between ask and record)."""
    with Session(engine) as s:
        known = set(
            s.scalars(
                sa.select(ClaimRow.trial_number).where(
                    ClaimRow.study_id == study_id,
                    ClaimRow.state == CLAIM_ACTIVE,
                    ClaimRow.trial_number.is_not(None),
                )
            )
        )
    try:
        oid = storage.get_study_id_from_name(study_name)
    except KeyError:
        return
    # What the database holds as running, in one query (the service's tables and Optuna's
    # share it): a running trial whose finish a worker has not written has its claim active.
    for number, started in st.running_trials(engine, oid):
        # Optuna stores naive local times; astimezone() reads a naive time as local.
        start = started.astimezone(dt.UTC) if started else None
        if number not in known and start is not None and start < cutoff:
            _fail_lost_trial(engine, storage, study_name, number, lease)


def _fail_lost_trial(
    engine: Engine,
    storage: optuna.storages.BaseStorage,
    study_name: str,
    number: int,
    lease: float,
) -> FrozenTrial | None:
    """Mark a lost claim's running trial failed (the reason, the lost mark, the state);
    returns the trial instead when its worker told it while this ran (its result stands),
    None otherwise."""
    try:
        study_id = storage.get_study_id_from_name(study_name)
        trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, number)
        trial = storage.get_trial(trial_id)
    except KeyError:
        return None
    if trial.state != TrialState.RUNNING:
        return None
    try:
        storage.set_trial_user_attr(
            trial_id,
            st.FAILURE,
            f"worker lost: no heartbeat for {lease:g} s; the trial is run again",
        )
        storage.set_trial_user_attr(trial_id, st.LOST, True)
        storage.set_trial_state_values(trial_id, TrialState.FAIL)
    except optuna.exceptions.UpdateFinishedTrialError:
        now = storage.get_trial(trial_id)
        # Finished by its worker (told), or failed by another worker's reaper (lost): the
        # first is counted by the caller, the second is that reaper's.
        lost_elsewhere = now.state == TrialState.FAIL and bool(now.user_attrs.get(st.LOST))
        return None if lost_elsewhere else now
    if st.is_paper(trial):
        study = optuna.load_study(study_name=study_name, storage=storage)
        with Session(engine) as s:
            stored = s.scalar(sa.select(StudyRow.spec).where(StudyRow.name == study_name))
        if stored is not None:  # (a study the service did not make has no paper to redo)
            enqueue_paper(study, prepare(spec_of(stored)))
    elif st.START in trial.user_attrs:
        # A lost start (known good, warm) is tried again, as the paper's is.
        study = optuna.load_study(study_name=study_name, storage=storage)
        study.enqueue_trial(trial.params, user_attrs={st.START: trial.user_attrs[st.START]})
    return None
