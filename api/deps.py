"""What the routes depend on, as ``Annotated`` dependencies (FastAPI's template does the same).

A route names what it needs by type: ``Ctx`` (the app's context: settings, our engine,
Optuna's storage), ``Db`` (a session on our tables), ``Study`` (the study row of the path's
``study_id``, or a 404), and ``AUTH`` in its ``dependencies`` when it changes anything. The
helpers below read Optuna's side of a study for the routes, with the errors the handlers of
``api.errors`` turn into 404 and 409 answers.
"""

from __future__ import annotations

import asyncio
import gzip
import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Hashable
from dataclasses import dataclass, field
from typing import Annotated, Any, Generic, TypeVar

import optuna
from fastapi import Depends, Path, Query, Request
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from api.db import StudyRow
from api.errors import ConflictError, NotFoundError
from api.schemas import MAX_PAGE, StudyOut, TrialOut
from api.settings import Settings
from tuner import storage as st

log = logging.getLogger(__name__)

#: Largest id or trial number a path accepts (beyond it, no row can exist: a 404).
MAX_ID = 2**62


K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class Kept(Generic[K, V]):
    """What a process keeps of things that never change once read, the most recently used
    ``size`` first, shared by the event loop and the thread pool's routes (a lock)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: K) -> V | None:
        with self._lock:
            item = self._items.get(key)
            if item is not None:
                self._items.move_to_end(key)
            return item

    def put(self, key: K, item: V) -> None:
        with self._lock:
            self._items[key] = item
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)


def finished_trials() -> Kept[int, TrialOut]:
    """The run history's view of finished trials (``api.responses.trial_out``), by Optuna
    trial id.

    Why: a finished trial never changes, and dashboards poll the same pages; reading and
    converting a page of trials was most of a page request's CPU. Only trials read as
    finished are kept (a running one changes until it ends). One per process and database
    (trial ids are the database's)."""
    return Kept(2_000)


def frozen_trials() -> Kept[tuple[int | None, int], FrozenTrial]:
    """Finished trials as Optuna's ``FrozenTrial``, by (Optuna study id, number): what
    ``Context.trial`` read. A finished trial never changes (Optuna refuses to update one);
    callers must not modify what they get."""
    return Kept(256)


class Summaries:
    """Serialized study summaries (``GET /studies/{id}/summary``), first loads and polls,
    kept while the study's own view (``StudyOut``: counts, best, state) is the one they
    were made with; the most recent ``size`` asked for. Only the event loop uses it.

    Why polls too: every dashboard on a study that has caught up polls with the same
    ``since`` (the ``seq`` of the last answer), so they ask the same question until the
    study changes; a poll at 100,012 trials cost 9-10 ms of CPU (its top 50 with weights).

    A large body is kept gzipped too, compressed once, for the clients that accept it: a
    first load at 100,012 trials is 300 kB of JSON, 72 kB gzipped, for a dashboard across a
    network (on the loopback the load benchmark's latency did not change measurably).

    A large running study's answer is remade off the event loop (``refresh``): once it is
    older than ``max_age``, the requests that find it get it once more while one worker
    thread makes its successor, instead of each waiting for a make on the loop (a first
    load at 30,013 trials took 62 ms of the loop, once a second, and every request that
    arrived meanwhile waited for it: the 50-client p99 was 108 ms, that path's 134 ms)."""

    #: Bodies from this size on are also kept gzipped.
    GZIP_FROM = 16_384

    def __init__(self, size: int = 256, max_bytes: int = 32 << 20, max_age: float = 0.0) -> None:
        self.size = size
        # Bodies go up to a few MB (20,000 points asked for): bounded in bytes as well.
        self.max_bytes = max_bytes
        #: Seconds a running study's answer is served after the study changed
        #: (``Settings.summary_max_age``).
        self.max_age = max_age
        self.bytes = 0
        self._items: OrderedDict[Hashable, _Kept] = OrderedDict()
        #: The refreshes under way, by key (kept referenced so that they run to the end).
        self._refreshing: dict[Hashable, asyncio.Task[None]] = {}

    def stale(self, key: Hashable, study: StudyOut) -> tuple[bytes, bytes | None] | None:
        """The body kept for ``key`` if it may still be served while its successor is
        made: the study and the kept answer both running, the answer not empty (as in
        ``get``), however old; else None."""
        item = self._items.get(key)
        if item is None or item.empty or not (study.state == item.study.state == "running"):
            return None
        return item.body, item.gz

    def refresh(
        self, key: Hashable, study: StudyOut, make: Callable[[], bytes], *, empty: bool
    ) -> None:
        """Make ``key``'s answer again in a worker thread and keep it, unless that is under
        way already (one make per key at a time). A make that fails is logged; the next
        request tries again."""
        if key in self._refreshing:
            return

        async def run() -> None:
            try:
                body = await run_in_threadpool(make)
                self.put(key, study, body, empty=empty)
            except Exception:
                log.exception("summary %r: remaking it failed", key)
            finally:
                self._refreshing.pop(key, None)

        self._refreshing[key] = asyncio.get_running_loop().create_task(run())

    def get(self, key: Hashable, study: StudyOut) -> tuple[bytes, bytes | None] | None:
        """The body (and its gzipped form, if large) kept for ``key`` if it was made with
        this ``study``, or, while the study runs, made less than ``max_age`` seconds ago
        and not empty; else None. A state change (the study ending, cancelled) is never
        served late, nor an answer with nothing new in it (a page would ask the same again:
        a first load made before the study's first trial, a poll that had caught up)."""
        item = self._items.get(key)
        if item is None:
            return None
        if item.study != study and not (
            study.state == item.study.state == "running"
            and not item.empty
            and time.monotonic() - item.made < self.max_age
        ):
            return None
        self._items.move_to_end(key)
        return item.body, item.gz

    def put(
        self, key: Hashable, study: StudyOut, body: bytes, *, empty: bool = False
    ) -> tuple[bytes, bytes | None]:
        """Keep ``body`` (``empty``: it has no trial the asker did not have); returns it and
        its gzipped form (None for a small body)."""
        old = self._items.pop(key, None)
        if old is not None:
            self.bytes -= old.size
        # Level 1: on the event loop, once per answer; 300 kB of JSON to 72 kB in 4.7 ms
        # (level 6: 66 kB in 12.8 ms).
        gz = gzip.compress(body, compresslevel=1, mtime=0) if len(body) >= self.GZIP_FROM else None
        self._items[key] = item = _Kept(study, body, gz, time.monotonic(), empty)
        self.bytes += item.size
        while self._items and (len(self._items) > self.size or self.bytes > self.max_bytes):
            self.bytes -= self._items.popitem(last=False)[1].size
        return body, gz


@dataclass(frozen=True, slots=True)
class _Kept:
    """A kept summary: the study's view it was made with, its body, gzipped body, when,
    and whether it had nothing new for its asker."""

    study: StudyOut
    body: bytes
    gz: bytes | None
    made: float
    empty: bool

    @property
    def size(self) -> int:
        return len(self.body) + len(self.gz or b"")


@dataclass
class Context:
    """What the routes share: the settings, our engine, Optuna's (cached) storage."""

    settings: Settings
    engine: Engine
    storage: optuna.storages.BaseStorage
    #: The event loop's own engine on the same database, for the reads routes run on the
    #: loop ("Polled reads" below): used only in ``with`` blocks with no ``await`` inside,
    #: so the loop never waits for one of its connections. Why not ``engine``: its
    #: connections stay with a request until the request's teardown, which runs on the
    #: loop; a loop waiting for one of them waits for itself (seen on PostgreSQL under 50
    #: clients: the pool's 15 connections held, the server stuck until its 30 s timeout).
    reads: Engine
    optuna_ids: dict[str, int] = field(default_factory=dict)
    finished_trials: Kept[int, TrialOut] = field(default_factory=finished_trials)
    frozen_trials: Kept[tuple[int | None, int], FrozenTrial] = field(default_factory=frozen_trials)
    summaries: Summaries = field(default_factory=Summaries)
    #: Inline simulations in flight (``Settings.inline_runs``): a run that finds none free
    #: becomes a job instead of waiting.
    inline: threading.BoundedSemaphore | None = None

    def take_inline(self) -> bool:
        """Take an inline slot if one is free at once (give it back with ``give_inline``)."""
        if self.inline is None:
            self.inline = threading.BoundedSemaphore(max(self.settings.inline_runs, 1))
        return self.settings.inline_runs > 0 and self.inline.acquire(blocking=False)

    def give_inline(self) -> None:
        """Give back a slot ``take_inline`` took."""
        assert self.inline is not None
        self.inline.release()

    def optuna_id(self, name: str) -> int | None:
        """The Optuna study id of a study name (ids never change, so they are cached)."""
        if name not in self.optuna_ids:
            try:
                self.optuna_ids[name] = self.storage.get_study_id_from_name(name)
            except KeyError:
                return None
        return self.optuna_ids[name]

    def load_study(self, row: StudyRow) -> optuna.Study:
        """The Optuna study of a study row; 409 if it is gone."""
        try:
            return optuna.load_study(study_name=row.name, storage=self.storage)
        except KeyError:
            raise ConflictError(f"study {row.id} has no Optuna study (deleted?)") from None

    def study_attrs(self, row: StudyRow, engine: Engine | None = None) -> dict[str, Any]:
        """The Optuna study's user attributes (its spec, conditions, certifications);
        ``engine`` as in ``trial``."""
        oid = self.optuna_id(row.name)
        if oid is None:
            raise ConflictError(f"study {row.id} has no Optuna study (deleted?)")
        return st.study_user_attrs(self.storage, oid, engine)

    def trial(self, row: StudyRow, number: int, engine: Engine | None = None) -> FrozenTrial:
        """One trial of a study by number, without reading the whole study; 404 if none
        (``engine``: ``reads`` on the event loop, else Optuna's storage's own). A finished
        trial is kept (``frozen_trials``): ``/best`` and the export read the same two, the
        best and the paper's, on every poll (two reads of 6-7 statements each)."""
        if not 0 <= number < MAX_ID:
            raise NotFoundError(f"study {row.id} has no trial {number}")
        oid = self.optuna_id(row.name)
        key = (oid, number)
        kept = self.frozen_trials.get(key)
        if kept is not None:
            return kept
        try:
            ft = st.trial_by_number(self.storage, row.name, number, oid, engine)
        except KeyError:
            raise NotFoundError(f"study {row.id} has no trial {number}") from None
        if ft.state.is_finished():
            self.frozen_trials.put(key, ft)
        return ft

    def completed_trial(
        self, row: StudyRow, number: int, engine: Engine | None = None
    ) -> FrozenTrial:
        """``trial``, and a 409 unless it has completed."""
        ft = self.trial(row, number, engine)
        if ft.state != TrialState.COMPLETE:
            raise ConflictError(f"trial {number} of study {row.id} is {ft.state.name.lower()}")
        return ft


# Why these are ``async``: FastAPI runs a plain ``def`` dependency in its thread pool,
# and each hop to a thread and back cost ~1.2 ms of CPU and ~3 ms of latency on the README's
# Intel machine (a trivial route: 3.4 ms sync against 2.2 ms async), five hops a request.
# The context is an attribute, a Session connects only when a query first needs it.
#
# Polled reads on the event loop: ``get_study_row`` and the small, bounded reads the
# dashboards poll (the studies list, a study, a page of trials, one trial, ``/best``, the
# export, the summary within its defaults) are ``async`` and run on the event loop,
# database reads included. Measured (2026-12-17, the README's Intel machine,
# ``benchmarks/load.py``: 50 clients, 2 workers writing): in the thread pool a page of 50
# trials took 79 ms p50 / 411 ms p99 inside the app (7.6 ms alone), as every request
# thread and the loop take turns at one GIL and each SQLite call gives it up and waits up
# to the 5 ms switch interval to get it back; on the loop, one after another, 10 / 26 ms.
# The cost: while one runs nothing else does; each is a few indexed reads (SQLite: no
# network; PostgreSQL: a few local round trips, and MVCC reads wait for no lock) of at
# most ``MAX_PAGE`` trials. Routes that may take long (a simulation, a certification, a
# summary larger than its defaults, writes) stay plain ``def``s on the thread pool. What
# runs on the loop reads our tables through ``Context.reads`` (``loop_session``), never
# the ``Db`` session; Optuna's storage it may read as the threads do (its connections are
# held only inside Optuna's calls and our ``with`` blocks, and given back without the
# loop).


async def get_context(request: Request) -> Context:
    """The app's context (made once by ``create_app``)."""
    ctx: Context = request.app.state.ctx
    return ctx


Ctx = Annotated[Context, Depends(get_context)]


async def get_session(ctx: Ctx) -> AsyncIterator[Session]:
    """A session on our tables; rows stay usable after commit (responses are built after).

    Closing it gives its connection back to the pool, which rolls the connection back: on
    SQLite a call into the library without I/O, done here; on a server database a round
    trip, done in a thread."""
    s = Session(ctx.engine, expire_on_commit=False)
    try:
        yield s
    finally:
        if ctx.engine.dialect.name == "sqlite":
            s.close()
        else:
            await run_in_threadpool(s.close)


Db = Annotated[Session, Depends(get_session)]


def loop_session(ctx: Context) -> Session:
    """A session on ``Context.reads`` for a route on the event loop: use it as ``with
    loop_session(ctx) as s:`` around the reads, with no ``await`` inside."""
    return Session(ctx.reads, expire_on_commit=False)


async def get_study_row(ctx: Ctx, study_id: Annotated[int, Path()]) -> StudyRow:
    """The study of the path's ``study_id``; 404 if there is none. One read by primary key,
    on the event loop with its own engine ("Polled reads"); the row comes detached, its
    columns loaded (a route that changes the study reads it again in its own session)."""
    row = None
    if 1 <= study_id < MAX_ID:
        with loop_session(ctx) as s:
            row = s.get(StudyRow, study_id)
    if row is None:
        raise NotFoundError(f"no study with id {study_id}")
    return row


Study = Annotated[StudyRow, Depends(get_study_row)]


def require_token(request: Request, ctx: Ctx) -> None:
    """With a token configured, a mutating request must carry it as a bearer token."""
    token = ctx.settings.token
    if token is None:
        return
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(
        given.strip().encode(), token.encode()
    ):
        raise StarletteHTTPException(
            401,
            "missing or wrong token: send 'Authorization: Bearer <SDRE_TUNE_API_TOKEN>'",
            headers={"WWW-Authenticate": "Bearer"},
        )


#: For the ``dependencies`` of every mutating route.
AUTH = Depends(require_token)

Offset = Annotated[int, Query(ge=0, le=10**9, description="Items to skip.")]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description="Page size.")]
TrialQuery = Annotated[int | None, Query(ge=0, le=10**9, description="Trial number.")]
