"""The service's tables (SQLAlchemy 2.0), its engine, and setting up a database.

One database URL holds both these tables and Optuna's storage. Our tables are prefixed
``sdre_`` and Alembic keeps our schema version in ``sdre_alembic_version``, because Optuna
runs its own Alembic migrations with the default ``alembic_version`` table in the same
database.

SQLite is the embedded default: WAL mode (readers do not block the writer, so the API can
serve while workers write) and a 30 s busy timeout on every connection. PostgreSQL works by
URL; its connections are checked before use so that a restarted server is reconnected.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from tuner.storage import SQLITE_BUSY_TIMEOUT, engine_options

#: Study states; ``queued -> running -> completed | failed | cancelled``.
QUEUED, RUNNING, COMPLETED, FAILED, CANCELLED = (
    "queued",
    "running",
    "completed",
    "failed",
    "cancelled",
)
STATES = (QUEUED, RUNNING, COMPLETED, FAILED, CANCELLED)
ACTIVE_STATES = (QUEUED, RUNNING)

#: Claim (lease) states: a worker holds ``active`` claims; ``done`` counted against the
#: budget; ``lost`` when its worker stopped renewing it (the slot goes back to the budget).
CLAIM_ACTIVE, CLAIM_DONE, CLAIM_LOST = "active", "done", "lost"

#: Job kinds (``api.jobs``): one closed-loop run, a certification on held-out conditions, a
#: vehicle identified from an uploaded log.
JOB_SIMULATE, JOB_CERTIFY, JOB_IDENTIFY = "simulate", "certify", "identify"
JOB_KINDS = (JOB_SIMULATE, JOB_CERTIFY, JOB_IDENTIFY)

#: Chunk states: ``queued`` (any worker may take it), ``claimed`` (a worker holds its lease),
#: ``done`` (its result is stored).
CHUNK_QUEUED, CHUNK_CLAIMED, CHUNK_DONE = "queued", "claimed", "done"


class DatabaseError(ValueError):
    """The database URL is unusable; the message says why in one line."""


def utcnow() -> dt.datetime:
    """Timezone-aware now (stored as UTC)."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(sa.types.TypeDecorator[dt.datetime]):
    """A timestamp that comes back timezone-aware on SQLite too (which drops the zone)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC) if value is not None else None

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value


class Base(DeclarativeBase):
    """Declarative base of the service's tables."""


class StudyRow(Base):
    """A tuning study as the queue sees it; its trials live in Optuna's storage.

    ``n_claimed`` counts the trial slots workers hold or have finished; a worker claims a
    slot with one guarded ``UPDATE ... WHERE n_claimed < n_trials``, which is what keeps the
    budget exact with many workers. ``n_done`` counts trials that finished (complete, pruned
    or failed candidates); trials lost with a crashed worker do not count.
    """

    __tablename__ = "sdre_studies"

    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(sa.String(100), unique=True)
    spec: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    state: Mapped[str] = mapped_column(sa.String(16), index=True, default=QUEUED)
    n_trials: Mapped[int] = mapped_column(sa.Integer)
    n_claimed: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_done: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_complete: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_pruned: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_failed: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_lost: Mapped[int] = mapped_column(sa.Integer, default=0)
    best_value: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    best_trial: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    paper_value: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    #: The trial that ran the paper's (baseline) gains, once it has finished.
    paper_trial: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    error: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class ClaimRow(Base):
    """One trial slot a worker holds: a lease it renews while the trial runs."""

    __tablename__ = "sdre_claims"
    __table_args__ = (sa.Index("ix_sdre_claims_state_heartbeat", "state", "heartbeat_at"),)

    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    study_id: Mapped[int] = mapped_column(sa.ForeignKey("sdre_studies.id", ondelete="CASCADE"))
    worker: Mapped[str] = mapped_column(sa.String(100))
    trial_number: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    state: Mapped[str] = mapped_column(sa.String(16), default=CLAIM_ACTIVE)
    claimed_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    heartbeat_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class TrialSummaryRow(Base):
    """What the pages need of one finished trial, written with its count (``queue.finish``).

    Why a table of our own: the best trial, the Pareto front, the best-so-far curve and a
    bounded sample for the charts are then indexed reads, whatever the size of the study,
    instead of building every trial from Optuna's tables on each request. ``level`` is the
    number of trailing zero bits of the trial number (trial 0 has the top level): the trials
    of level >= L are every 2**L-th trial, a sample that only thins as the study grows, so a
    page can keep what it has and ask for what is new (by ``seq``).
    """

    __tablename__ = "sdre_trial_summaries"
    __table_args__ = (
        sa.Index("ix_sdre_trial_summaries_level", "study_id", "level", "seq"),
        sa.Index("ix_sdre_trial_summaries_value", "study_id", "counted", "value"),
        sa.Index("ix_sdre_trial_summaries_marks", "study_id", "improved", "seq"),
    )

    study_id: Mapped[int] = mapped_column(
        sa.ForeignKey("sdre_studies.id", ondelete="CASCADE"), primary_key=True
    )
    number: Mapped[int] = mapped_column(sa.Integer, primary_key=True)
    #: The order trials were counted in: the study's ``n_done`` once this one was counted
    #: (rows with ``seq <= n_done`` are committed when a reader sees ``n_done``, so a page
    #: that asks for ``seq`` after the last it has misses none, whatever order they finish in).
    seq: Mapped[int] = mapped_column(sa.Integer)
    #: ``complete``, ``pruned`` or ``fail`` (a failed candidate, even one Optuna holds as
    #: complete with the objective's failure value).
    counted: Mapped[str] = mapped_column(sa.String(8))
    value: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    value2: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    paper: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    #: A new best when it finished (single objective), or it joined the front (two).
    improved: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    #: On the Pareto front now (multi-objective studies).
    front: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    level: Mapped[int] = mapped_column(sa.SmallInteger)
    #: The candidate's values (the 18 weights Q then R, then any extra group's entries, in
    #: ``tuner.candidate.entry_names`` order), for the parallel coordinates.
    weights: Mapped[list[float] | None] = mapped_column(sa.JSON, nullable=True)
    finished_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class WorkerRow(Base):
    """A worker process, for ``/healthz`` and the dashboard (last heartbeat)."""

    __tablename__ = "sdre_workers"

    id: Mapped[str] = mapped_column(sa.String(100), primary_key=True)
    host: Mapped[str] = mapped_column(sa.String(255))
    pid: Mapped[int] = mapped_column(sa.Integer)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    heartbeat_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    trials_done: Mapped[int] = mapped_column(sa.Integer, default=0)


class JobRow(Base):
    """Long work off the request path: a simulation or a certification, run by the workers.

    A job is split into chunks (``JobChunkRow``; a simulation is one, a certification one per
    range of conditions) that any worker may take; ``chunks_done`` counts those whose result
    is stored, and the worker that stores the last one assembles the result. States as a
    study's: ``queued -> running -> completed | failed | cancelled``.
    """

    __tablename__ = "sdre_jobs"
    __table_args__ = (sa.Index("ix_sdre_jobs_state_priority", "state", "priority", "id"),)

    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(sa.String(16))
    state: Mapped[str] = mapped_column(sa.String(16), default=QUEUED)
    #: Higher first among queued jobs (then the oldest).
    priority: Mapped[int] = mapped_column(sa.Integer, default=0)
    #: Who asked (a fingerprint of the bearer token, "" without one): the per-token bound.
    owner: Mapped[str] = mapped_column(sa.String(32), default="", index=True)
    #: What to run, resolved at submission (uploads inlined, seeds drawn): workers read only it.
    spec: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    n_chunks: Mapped[int] = mapped_column(sa.Integer)
    chunks_done: Mapped[int] = mapped_column(sa.Integer, default=0)
    #: Units of work in all and done (conditions of a certification; 1 for a simulation).
    total: Mapped[int] = mapped_column(sa.Integer)
    done: Mapped[int] = mapped_column(sa.Integer, default=0)
    result: Mapped[dict[str, Any] | None] = mapped_column(sa.JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class JobChunkRow(Base):
    """One piece of a job a worker takes: conditions ``lo:hi`` of a certification (0:1 of
    a simulation), with its lease; the result once done."""

    __tablename__ = "sdre_job_chunks"
    __table_args__ = (
        sa.Index("ix_sdre_job_chunks_job", "job_id", "index", unique=True),
        sa.Index("ix_sdre_job_chunks_state_heartbeat", "state", "heartbeat_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(sa.ForeignKey("sdre_jobs.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(sa.Integer)
    lo: Mapped[int] = mapped_column(sa.Integer)
    hi: Mapped[int] = mapped_column(sa.Integer)
    state: Mapped[str] = mapped_column(sa.String(16), default=CHUNK_QUEUED)
    worker: Mapped[str | None] = mapped_column(sa.String(100), nullable=True)
    #: Times it was taken (a chunk lost with its worker is taken again).
    attempts: Mapped[int] = mapped_column(sa.Integer, default=0)
    claimed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    result: Mapped[Any | None] = mapped_column(sa.JSON, nullable=True)


class _Document:
    """Columns of an uploaded file stored by content hash (vehicles and missions)."""

    hash: Mapped[str] = mapped_column(sa.String(16), primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(100), index=True)
    description: Mapped[str] = mapped_column(sa.Text, default="")
    #: The parsed file (TOML or YAML as JSON data); the hash is of its canonical JSON.
    document: Mapped[dict[str, Any]] = mapped_column(sa.JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class VehicleRow(_Document, Base):
    """An uploaded vehicle file (validated before it is stored)."""

    __tablename__ = "sdre_vehicles"


class MissionRow(_Document, Base):
    """An uploaded mission file (validated before it is stored)."""

    __tablename__ = "sdre_missions"


def check_url(url: str) -> str:
    """Refuse URLs the service cannot share between processes; returns the URL to use.

    A plain ``postgresql://`` URL gets the psycopg (3) driver, the one this package installs
    (SQLAlchemy's default for that scheme would be psycopg2).
    """
    if not isinstance(url, str) or not url.strip():
        raise DatabaseError("database URL is empty")
    try:
        u = make_url(url)
    except ArgumentError:
        raise DatabaseError(
            f"cannot parse database URL {url!r} (expected e.g. sqlite:///sdre-tune.db or "
            "postgresql://user:password@host/db)"
        ) from None
    if u.get_backend_name() == "sqlite":
        if not u.database or u.database == ":memory:":
            raise DatabaseError(
                "an in-memory SQLite database cannot be shared with worker processes; "
                "give a file, e.g. sqlite:///sdre-tune.db"
            )
        return url
    if u.get_backend_name() != "postgresql":
        raise DatabaseError(
            f"unsupported database {u.get_backend_name()!r}: use sqlite:/// or postgresql://"
        )
    if u.drivername == "postgresql":
        return u.set(drivername="postgresql+psycopg").render_as_string(hide_password=False)
    return url


def is_sqlite(url: str) -> bool:
    """True for SQLite URLs."""
    return make_url(url).get_backend_name() == "sqlite"


def make_engine(url: str, *, reads: bool = False) -> Engine:
    """An engine on ``url`` (checked and completed with ``check_url``).

    ``reads``: an engine only for reads (the API's event loop, ``api.deps.Context.reads``):
    on PostgreSQL in autocommit, so a read is one round trip and not three (``BEGIN``, the
    query, ``ROLLBACK`` when the connection goes back to the pool; under READ COMMITTED
    each statement takes its own snapshot either way). SQLite keeps its transactions,
    which cost no round trip there and give a read of several statements one snapshot."""
    url = check_url(url)
    options = engine_options(url)
    if reads and not is_sqlite(url):
        options["isolation_level"] = "AUTOCOMMIT"
    try:
        engine = sa.create_engine(url, **options)
    except Exception as exc:  # a missing driver, a bad option: one line for the user
        raise DatabaseError(f"cannot open database {url!r}: {first_line(exc)}") from None
    if is_sqlite(url):

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute(f"PRAGMA busy_timeout = {int(SQLITE_BUSY_TIMEOUT * 1000)}")
            cur.execute("PRAGMA foreign_keys = ON")
            cur.close()

    return engine


def first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def sqlite_path(url: str) -> Path | None:
    """The file of a SQLite URL, else None."""
    if not is_sqlite(url):
        return None
    db = make_url(url).database
    return Path(db) if db else None


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive inter-process lock on a side file next to a SQLite database.

    Why: SQLite cannot lock rows, and Optuna pops an enqueued trial with a read followed by a
    write, so two processes can pop the same one; the processes of one SQLite database all run
    on one machine, where an ``flock`` serializes them.
    """
    lock = path.with_name(path.name + ".lock")
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def setup_lock(url: str, engine: Engine) -> Iterator[None]:
    """Serialize schema set-up between processes that start together on one database."""
    path = sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with file_lock(path):
            yield
        return
    with engine.connect() as conn:
        # A session-level advisory lock: migrations of several starting workers queue here.
        conn.execute(sa.text("SELECT pg_advisory_lock(72411)"))
        conn.commit()
        try:
            yield
        finally:
            conn.execute(sa.text("SELECT pg_advisory_unlock(72411)"))
            conn.commit()
