"""Jobs: simulations and certifications run by the workers, off the request path.

A job is a row (``JobRow``: what to run, resolved at submission, its state, progress,
result, error and timestamps) and its chunks (``JobChunkRow``), each a piece any worker may
take with a lease, as it takes a trial slot (``api.queue``): one guarded ``UPDATE ... WHERE
state = 'queued'`` claims a chunk, the worker's heartbeat renews the lease, and a chunk whose
lease ran out (its worker was killed) goes back to the queue for another worker. A simulation
is one chunk; a certification one chunk per range of ``CHUNK_CONDITIONS`` conditions, so
1,000 conditions keep every worker busy (on every machine that reaches the database).

A chunk's result is stored by one guarded ``UPDATE ... WHERE state = 'claimed' AND worker =
<me>``: a worker whose lease was taken over cannot store it too, so no condition is counted
twice, and one that is lost is run again, so none is missing. The worker that stores the last
chunk assembles the job's result in the same transaction's aftermath; a job left with every
chunk done and no result (its assembler died) is assembled by the reaper. A certification's
report does not depend on the split: each chunk is whole lane groups of the same draw
(``tuner.certify.run_part``).

Back-pressure: ``submit`` refuses a job when ``Settings.max_jobs`` are queued or running
(``Settings.max_jobs_per_token`` per bearer token), with ``QueueFullError`` (HTTP 429 with
``Retry-After``). Which work a worker takes: a worker alternates: after a trial it takes a
job's chunk if one is queued, after a chunk a trial if a study has a slot, and either when
the other has none. So neither a burst of jobs nor a 100,000-trial study starves the other:
with both waiting, each gets every other turn of every worker. Among jobs, the higher
``priority`` first (simulations 1, certifications 0: the short, interactive runs before the
long ones), then the oldest.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import logging
import math
import threading
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from api.db import (
    ACTIVE_STATES,
    CANCELLED,
    CHUNK_CLAIMED,
    CHUNK_DONE,
    CHUNK_QUEUED,
    COMPLETED,
    FAILED,
    JOB_CERTIFY,
    JOB_IDENTIFY,
    JOB_SIMULATE,
    QUEUED,
    RUNNING,
    JobChunkRow,
    JobRow,
    utcnow,
)
from api.queue import ConflictError, NotFoundError

log = logging.getLogger("sdre_tune.jobs")

#: Conditions per certification chunk: 8 lane groups, about 10-30 s of one core for a pair
#: of gain sets on the ``-real``/``-nav`` scenarios; short enough that a killed worker loses
#: little, long enough that the bookkeeping is noise.
CHUNK_CONDITIONS = 64

#: The inline budget: a simulation the API answers itself is on the fast engine with at most
#: this many steps (60 s at the scenarios' 10 ms step: about 0.1-0.5 s of one core, measured
#: on the README's machine); anything longer, or on the reference engine, is a job.
INLINE_MAX_STEPS = 6000

#: Seconds a client told 429 is asked to wait before trying again, at least.
RETRY_AFTER_MIN = 2

#: Priorities of the kinds (higher first).
PRIORITY = {JOB_SIMULATE: 1, JOB_CERTIFY: 0, JOB_IDENTIFY: 0}

#: ``submit``'s count and insert are one step per process (the bound is exact for one API
#: process; with several, each checks what is committed, so a burst may pass it by a few).
_submit_lock = threading.Lock()


class QueueFullError(Exception):
    """Too many jobs wait or run (HTTP 429); ``retry_after`` is seconds to wait."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__(message)
        self.retry_after = retry_after


@dataclass(frozen=True)
class ChunkClaim:
    """A chunk a worker holds."""

    id: int
    job_id: int
    kind: str
    spec: dict[str, Any]
    index: int
    lo: int
    hi: int


def owner_of(token: str | None) -> str:
    """Who a request is, for the per-token bound: a fingerprint of its bearer token ("" for
    none; the token itself is never stored)."""
    if not token:
        return ""
    return hashlib.sha256(token.encode()).hexdigest()[:16]


def chunk_ranges(kind: str, total: int) -> list[tuple[int, int]]:
    """The chunks of a job of ``total`` units: one for a simulation, ranges of whole lane
    groups of about ``CHUNK_CONDITIONS`` for a certification."""
    if kind in (JOB_SIMULATE, JOB_IDENTIFY):
        return [(0, 1)]
    from tuner.certify import split

    return split(total, max(1, math.ceil(total / CHUNK_CONDITIONS)))


def submit(
    session: Session,
    kind: str,
    spec: dict[str, Any],
    total: int,
    *,
    owner: str,
    max_jobs: int,
    max_per_owner: int,
) -> JobRow:
    """Queue a job of ``kind`` (``spec``: what its chunks run, resolved) in chunks.

    Raises
    ------
    QueueFullError
        ``max_jobs`` jobs are queued or running, or ``max_per_owner`` of this owner's.
    """
    ranges = chunk_ranges(kind, total)
    with _submit_lock:
        active = (
            sa.select(sa.func.count()).select_from(JobRow).where(JobRow.state.in_(ACTIVE_STATES))
        )
        n_all = int(session.scalar(active) or 0)
        n_mine = int(session.scalar(active.where(JobRow.owner == owner)) or 0)
        if n_all >= max_jobs or n_mine >= max_per_owner:
            mine = n_mine >= max_per_owner
            raise QueueFullError(
                f"{'this token has' if mine else 'the service has'} "
                f"{n_mine if mine else n_all} jobs queued or running (at most "
                f"{max_per_owner if mine else max_jobs}); retry later",
                _retry_after(session),
            )
        now = utcnow()
        row = JobRow(
            kind=kind,
            state=QUEUED,
            priority=PRIORITY[kind],
            owner=owner,
            spec=spec,
            n_chunks=len(ranges),
            chunks_done=0,
            total=total,
            done=0,
            created_at=now,
            updated_at=now,
        )
        session.add(row)
        session.flush()
        session.add_all(
            JobChunkRow(job_id=row.id, index=i, lo=lo, hi=hi, state=CHUNK_QUEUED, attempts=0)
            for i, (lo, hi) in enumerate(ranges)
        )
        session.commit()
    return row


def _retry_after(session: Session) -> int:
    """Seconds until a slot is likely free: the mean time of the chunks finished in the last
    ten minutes, at least ``RETRY_AFTER_MIN`` (a client polls again then, it is not told a
    promise)."""
    since = utcnow() - dt.timedelta(minutes=10)
    rows = session.execute(
        sa.select(JobRow.started_at, JobRow.finished_at, JobRow.n_chunks)
        .where(JobRow.state == COMPLETED, JobRow.finished_at >= since)
        .limit(50)
    ).all()
    per_chunk = [
        (f - s).total_seconds() / max(n, 1) for s, f, n in rows if s is not None and f is not None
    ]
    guess = sum(per_chunk) / len(per_chunk) if per_chunk else 0.0
    return max(RETRY_AFTER_MIN, math.ceil(guess))


# -- the workers' side ------------------------------------------------------------------
_QUEUED_CHUNKS = (
    sa.select(JobChunkRow.id)
    .join(JobRow, JobRow.id == JobChunkRow.job_id)
    .where(JobRow.state.in_(ACTIVE_STATES), JobChunkRow.state == CHUNK_QUEUED)
    .order_by(JobRow.priority.desc(), JobRow.id, JobChunkRow.index)
    .limit(20)
)


def has_active_jobs(engine: Engine) -> bool:
    """Whether a job is queued or running (a worker told to exit when idle waits for it)."""
    with engine.connect() as c:
        q = sa.select(JobRow.id).where(JobRow.state.in_(ACTIVE_STATES)).limit(1)
        return c.execute(q).first() is not None


def claim_chunk(engine: Engine, worker: str) -> ChunkClaim | None:
    """Take the first queued chunk (priority, then age), or None. Looking is a read with no
    commit: a worker looks before every trial (the trial's three commits stay three)."""
    with engine.connect() as c:
        ids = [r[0] for r in c.execute(_QUEUED_CHUNKS)]
    for cid in ids:
        now = utcnow()
        with engine.begin() as c:
            won = c.execute(
                sa.update(JobChunkRow)
                .where(JobChunkRow.id == cid, JobChunkRow.state == CHUNK_QUEUED)
                .values(
                    state=CHUNK_CLAIMED,
                    worker=worker,
                    attempts=JobChunkRow.attempts + 1,
                    claimed_at=now,
                    heartbeat_at=now,
                )
            ).rowcount
            if won != 1:
                continue  # another worker took it first
            row = c.execute(
                sa.select(
                    JobChunkRow.job_id,
                    JobChunkRow.index.label("chunk"),  # not ``index``: a Row's own method
                    JobChunkRow.lo,
                    JobChunkRow.hi,
                    JobRow.kind,
                    JobRow.spec,
                    JobRow.state,
                )
                .join(JobRow, JobRow.id == JobChunkRow.job_id)
                .where(JobChunkRow.id == cid)
            ).one()
            if row.state not in ACTIVE_STATES:  # cancelled since the select: give it back
                c.execute(
                    sa.update(JobChunkRow)
                    .where(JobChunkRow.id == cid)
                    .values(state=CHUNK_QUEUED, worker=None)
                )
                continue
            c.execute(
                sa.update(JobRow)
                .where(JobRow.id == row.job_id, JobRow.state.in_(ACTIVE_STATES))
                .values(
                    state=RUNNING,
                    started_at=sa.func.coalesce(JobRow.started_at, now),
                    updated_at=now,
                )
            )
        return ChunkClaim(cid, row.job_id, row.kind, row.spec, row.chunk, row.lo, row.hi)
    return None


def renew(engine: Engine, worker: str) -> None:
    """Renew the leases of the chunks ``worker`` holds (its heartbeat)."""
    with engine.begin() as c:
        c.execute(
            sa.update(JobChunkRow)
            .where(JobChunkRow.worker == worker, JobChunkRow.state == CHUNK_CLAIMED)
            .values(heartbeat_at=utcnow())
        )


def store_chunk(engine: Engine, claim: ChunkClaim, worker: str, result: Any, units: int) -> bool:
    """Store a chunk's result and count it; True when this was the job's last chunk (the
    caller assembles the job). False too when the chunk is no longer this worker's (its
    lease was taken over, or the job was cancelled): the result is dropped."""
    now = utcnow()
    with engine.begin() as c:
        stored = c.execute(
            sa.update(JobChunkRow)
            .where(
                JobChunkRow.id == claim.id,
                JobChunkRow.state == CHUNK_CLAIMED,
                JobChunkRow.worker == worker,
            )
            .values(state=CHUNK_DONE, result=result, heartbeat_at=now)
        ).rowcount
        if stored != 1:
            return False
        counted = c.execute(
            sa.update(JobRow)
            .where(JobRow.id == claim.job_id, JobRow.state == RUNNING)
            .values(chunks_done=JobRow.chunks_done + 1, done=JobRow.done + units, updated_at=now)
        ).rowcount
        if counted != 1:
            return False
        # Read in the same transaction, after our increment: the row is ours until commit
        # (PostgreSQL's row lock, SQLite's one writer), so exactly one worker sees the last.
        done, n = c.execute(
            sa.select(JobRow.chunks_done, JobRow.n_chunks).where(JobRow.id == claim.job_id)
        ).one()
    return bool(done == n)


def chunk_results(engine: Engine, job_id: int) -> list[Any]:
    """The stored results of a job's chunks, in chunk order."""
    with engine.connect() as c:
        rows = c.execute(
            sa.select(JobChunkRow.result)
            .where(JobChunkRow.job_id == job_id, JobChunkRow.state == CHUNK_DONE)
            .order_by(JobChunkRow.index)
        ).all()
    return [r[0] for r in rows]


def complete(engine: Engine, job_id: int, result: dict[str, Any]) -> bool:
    """Record a running job's result (False: it was cancelled or already completed)."""
    now = utcnow()
    with engine.begin() as c:
        return bool(
            c.execute(
                sa.update(JobRow)
                .where(JobRow.id == job_id, JobRow.state == RUNNING)
                .values(state=COMPLETED, result=result, finished_at=now, updated_at=now)
            ).rowcount
        )


def fail(engine: Engine, job_id: int, message: str) -> None:
    """End an active job as failed with a one-line ``message``."""
    now = utcnow()
    with engine.begin() as c:
        c.execute(
            sa.update(JobRow)
            .where(JobRow.id == job_id, JobRow.state.in_(ACTIVE_STATES))
            .values(state=FAILED, error=message[:2000], finished_at=now, updated_at=now)
        )


def cancel(engine: Engine, job_id: int) -> None:
    """Cancel a queued or running job: no chunk of it is taken again, and a chunk running
    now is dropped when it ends.

    Raises
    ------
    NotFoundError
        No such job.
    ConflictError
        It has ended (completed, failed or cancelled).
    """
    now = utcnow()
    with engine.begin() as c:
        n = c.execute(
            sa.update(JobRow)
            .where(JobRow.id == job_id, JobRow.state.in_(ACTIVE_STATES))
            .values(state=CANCELLED, finished_at=now, updated_at=now)
        ).rowcount
        if n == 1:
            return
        state = c.execute(sa.select(JobRow.state).where(JobRow.id == job_id)).scalar()
    if state is None:
        raise NotFoundError(f"no job with id {job_id}")
    raise ConflictError(f"job {job_id} has ended ({state}); there is nothing to cancel")


def reap(engine: Engine, lease: float) -> tuple[int, list[int]]:
    """Give back the chunks whose lease ran out (their worker died); returns how many, and
    the running jobs with every chunk stored but no result for a lease (their assembler
    died), for the caller to assemble."""
    cutoff = utcnow() - dt.timedelta(seconds=lease)
    with engine.begin() as c:
        n = c.execute(
            sa.update(JobChunkRow)
            .where(JobChunkRow.state == CHUNK_CLAIMED, JobChunkRow.heartbeat_at < cutoff)
            .values(state=CHUNK_QUEUED, worker=None)
        ).rowcount
        stale = [
            r[0]
            for r in c.execute(
                sa.select(JobRow.id).where(
                    JobRow.state == RUNNING,
                    JobRow.chunks_done == JobRow.n_chunks,
                    JobRow.updated_at < cutoff,
                )
            )
        ]
    if n:
        log.warning("gave back %d job chunk(s) whose worker stopped renewing them", n)
    return int(n), stale


def get(session: Session, job_id: int) -> JobRow:
    """A job's row (``NotFoundError`` if there is none)."""
    row = session.get(JobRow, job_id)
    if row is None:
        raise NotFoundError(f"no job with id {job_id}")
    return row
