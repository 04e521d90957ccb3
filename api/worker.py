"""A worker process: claim a trial slot or a job's chunk, run it, count it, repeat.

A worker needs nothing but the database URL, so ``sdre-tune worker --db URL`` can run on any
machine that reaches the database. It keeps one ``Tuning`` (objective with the paper's
baseline runs, search space, sampler) per study it has worked on, asks Optuna for a trial,
evaluates it, tells the result and counts it in the queue. A background thread renews the
leases of its claims; database errors (a restarting PostgreSQL) are retried, not fatal.

Jobs (``api.jobs``: simulations and certifications) are taken in chunks beside the trials,
alternately: after a trial a queued chunk first, after a chunk a trial first (the rule and
why: ``api.jobs``).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import optuna
from optuna.trial import TrialState
from sqlalchemy.engine import Connection
from sqlalchemy.exc import DBAPIError, OperationalError

from api import job_work, jobs, queue, summaries
from api.db import check_url, file_lock, sqlite_path, utcnow
from api.migrate import init_db
from api.settings import DEFAULT_LEASE
from api.specs import spec_of
from tuner import storage as st
from tuner.objective import CandidateFailed
from tuner.optuna_adapter import trial_id
from tuner.optuna_adapter.batched import BatchedRDBStorage, forget, release
from tuner.study import TunerError, Tuning, open_tuning

log = logging.getLogger("sdre_tune.worker")

#: What a database outage looks like: SQLAlchemy's errors, and Optuna's wrapping of them.
DB_ERRORS = (OperationalError, DBAPIError, optuna.exceptions.StorageInternalError)

OUTAGE_REASON = "database unavailable during the trial; its slot was given back and run again"

T = TypeVar("T")


class Worker:
    """Runs trials of queued studies until stopped.

    Parameters
    ----------
    url : str
        Database URL (our tables and Optuna's storage).
    lease : float
        Seconds after which a claim that was not renewed is lost.
    poll : float
        Seconds to wait when there is no work.
    engine : {"fast", "reference"}
        Simulation engine.
    parent_pid : int, optional
        The ``sdre-tune serve`` that started this worker: when it is gone (killed, even with
        SIGKILL), the worker finishes its trial and exits rather than live on as an orphan.
    """

    def __init__(
        self,
        url: str,
        *,
        lease: float = DEFAULT_LEASE,
        poll: float = 1.0,
        engine: str = "fast",
        parent_pid: int | None = None,
        batched: bool = True,
    ) -> None:
        self.url = url = check_url(url)
        self.lease = lease
        self.poll = poll
        self.sim_engine = engine
        self.id = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.db = init_db(url)
        # Batched: a trial's parameters and attributes are written with its final state
        # (``batched=False``, Optuna's own storage, is for the overhead benchmark).
        rdb = st.rdb_storage(url)
        self.storage: optuna.storages.BaseStorage = (
            BatchedRDBStorage(backend=rdb) if batched else rdb
        )
        self._tunings: dict[int, Tuning] = {}
        self._stop = threading.Event()
        self._last_reap = 0.0
        self.trials_run = 0
        self.chunks_run = 0
        self.parent_pid = parent_pid
        # Which kind of work to look for first: alternates (api.jobs, "Which work").
        self._jobs_first = True

    # -- control -------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop after the current trial."""
        self._stop.set()

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT finish the current trial, then exit."""

        def handler(signum: int, _frame: Any) -> None:
            log.info("worker %s: signal %d, stopping after the current trial", self.id, signum)
            self.stop()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def run(self, *, max_trials: int | None = None, exit_when_idle: bool = False) -> int:
        """Work until stopped (or ``max_trials`` run, or, with ``exit_when_idle``, until no
        study is queued or running)."""
        host, pid = socket.gethostname(), os.getpid()
        self._retry(lambda: queue.register_worker(self.db, self.id, host, pid))
        beat = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        beat.start()
        # The niceness too: ``sdre-tune worker`` lowers its priority (Settings.worker_nice).
        nice = os.nice(0) if hasattr(os, "nice") else 0
        idle = hasattr(os, "SCHED_IDLE") and os.sched_getscheduler(0) == os.SCHED_IDLE
        # As the API's (api/app.py, lifespan): the modules loaded by now stay, so the
        # collector's full passes need not scan them (100-200 ms each every few seconds).
        gc.collect()
        gc.freeze()
        log.info(
            "worker %s: started on %s (nice %d%s)",
            self.id,
            _safe_url(self.url),
            nice,
            ", SCHED_IDLE" if idle else "",
        )
        try:
            while not self._stop.is_set():
                if max_trials is not None and self.trials_run >= max_trials:
                    break
                self._check_parent()
                if self._stop.is_set():
                    break
                try:
                    self._maybe_reap()
                    work = self._next_work()
                except DB_ERRORS as exc:
                    log.warning(
                        "worker %s: database unavailable (%s); retrying", self.id, _line(exc)
                    )
                    self._stop.wait(min(5.0, self.poll * 2))
                    continue
                if work is None:
                    # Idle means no study or job is active at all: a running one whose work
                    # is all claimed may still lose a piece to a dead worker, to be run here.
                    if exit_when_idle and not self._retry(
                        lambda: queue.has_active_studies(self.db) or jobs.has_active_jobs(self.db)
                    ):
                        break
                    self._stop.wait(self.poll)
                    continue
                if isinstance(work, jobs.ChunkClaim):
                    self._jobs_first = False
                    self._run_chunk(work)
                else:
                    self._jobs_first = True
                    self._run_claim(work)
        finally:
            self._stop.set()
            with contextlib.suppress(Exception):
                queue.unregister_worker(self.db, self.id)
        return self.trials_run

    def _next_work(self) -> queue.Claim | jobs.ChunkClaim | None:
        """A job's chunk or a trial slot, the kind not taken last time first."""
        takers: list[Callable[[], queue.Claim | jobs.ChunkClaim | None]] = [
            lambda: jobs.claim_chunk(self.db, self.id),
            lambda: queue.claim(self.db, self.id),
        ]
        if not self._jobs_first:
            takers.reverse()
        for take in takers:
            work = take()
            if work is not None:
                return work
        return None

    # -- one chunk of a job --------------------------------------------------------------
    def _run_chunk(self, c: jobs.ChunkClaim) -> None:
        t0 = time.perf_counter()
        try:
            result, units = job_work.run_chunk(c.kind, c.spec, c.lo, c.hi)
        except DB_ERRORS as exc:
            # Not the job's fault: its chunk's lease runs out and another worker takes it.
            log.warning("job %s chunk %d: database unavailable (%s)", c.job_id, c.index, _line(exc))
            return
        except Exception as exc:
            # A job that cannot run (a spec that no longer resolves, a bug): recorded, and the
            # worker goes on. A diverging run is not this: it is in the result.
            message = f"{type(exc).__name__}: {_line(exc)}"
            log.error("job %s chunk %d: %s\n%s", c.job_id, c.index, message, traceback.format_exc())
            self._retry(lambda: jobs.fail(self.db, c.job_id, message))
            return
        last = self._retry(lambda: jobs.store_chunk(self.db, c, self.id, result, units))
        self.chunks_run += 1
        log.info(
            "job %s chunk %d (%d:%d): done in %.2f s%s",
            c.job_id,
            c.index,
            c.lo,
            c.hi,
            time.perf_counter() - t0,
            ", the last: assembling" if last else "",
        )
        if last:
            self._assemble(c.job_id)

    def _assemble(self, job_id: int) -> None:
        """Make and record a job's result from its chunks (this worker stored the last)."""
        from sqlalchemy.orm import Session

        with Session(self.db, expire_on_commit=False) as s:
            row = jobs.get(s, job_id)
            kind, spec, started = row.kind, row.spec, row.started_at
        try:
            parts = self._retry(lambda: jobs.chunk_results(self.db, job_id))
            seconds = (utcnow() - started).total_seconds() if started else 0.0
            result = job_work.assemble(kind, spec, parts, seconds)
            target = spec.get("target")
            if target is not None:
                # Stored with the trial, where the study page, /best and the export read it.
                sid = self._retry(lambda: self.storage.get_study_id_from_name(target["name"]))
                key = st.certification_key(int(target["trial"]))
                report = {k: v for k, v in result.items() if k not in ("study", "trial")}
                self._retry(lambda: self.storage.set_study_user_attr(sid, key, report))
        except DB_ERRORS:
            raise
        except Exception as exc:
            message = f"{type(exc).__name__}: {_line(exc)}"
            log.error("job %s: cannot assemble: %s\n%s", job_id, message, traceback.format_exc())
            self._retry(lambda: jobs.fail(self.db, job_id, message))
            return
        self._retry(lambda: jobs.complete(self.db, job_id, result))

    # -- one trial -----------------------------------------------------------------------
    def _tuning(self, c: queue.Claim) -> Tuning:
        t = self._tunings.get(c.study_id)
        if t is None:
            t = open_tuning(
                spec_of(c.spec),
                self.url,
                engine=self.sim_engine,
                storage=self.storage,
            )
            if t.adversarial is not None:
                sid = c.study_id
                t.on_grow = lambda: self._retry(lambda: queue.reset_best(self.db, sid))
            self._tunings[c.study_id] = t
        return t

    def _run_claim(self, c: queue.Claim) -> None:
        try:
            tuning = self._retry(lambda: self._tuning(c))
        except (TunerError, CandidateFailed) as exc:
            message = str(exc)
            log.error("study %s: cannot run: %s", c.study_id, message)
            self._retry(lambda: queue.fail_study(self.db, c.study_id, message))
            self._retry(lambda: queue.release(self.db, c))
            return
        created: list[int] = []  # the numbers the claim was recorded with, in the trial's commit
        try:
            with self._ask_lock(), self._record_on_create(c, created):
                trial = self._retry(tuning.study.ask)
        except Exception as exc:
            log.error("study %s: cannot start a trial: %s", c.study_id, _line(exc))
            self._retry(lambda: queue.release(self.db, c))
            self._stop.wait(self.poll)
            return
        if not created or created[-1] != trial.number:
            # Popped from the enqueued trials (not created), or Optuna's own storage.
            self._retry(lambda: queue.set_trial(self.db, c.id, trial.number))
        t0 = time.perf_counter()
        value, state, outage = self._evaluate(c, tuning, trial)
        # The objective's own time (its draws, closed-loop runs and metrics): the rest of a
        # trial's cycle is the service's bookkeeping (benchmarks/study_scale.py reads both).
        evaluated = time.perf_counter() - t0
        if outage:
            self._retry(lambda: trial.set_user_attr(st.FAILURE, OUTAGE_REASON))
            self._retry(lambda: trial.set_user_attr(st.LOST, True))
        attrs = self._retry(lambda: trial.user_attrs)  # read once, while it is held
        values = None if value is None else (value,) if isinstance(value, float) else value
        # A candidate scored with the objective's failure_value is complete for Optuna but a
        # failure for the study's counters (and never its best).
        how: queue.Counted = {
            "state": TrialState.FAIL if st.FAILURE in attrs else state,
            "values": values,
            "number": trial.number,
            "paper": bool(attrs.get(st.PAPER)),
            "weights": summaries.weights_of(attrs),
        }
        if tuning.adversarial is not None and st.CONDITION_SET in attrs:
            flown = attrs[st.CONDITION_SET]
            how["comparable"] = flown >= self._retry(tuning.condition_set)
        counts: list[bool] = []  # what the count in the trial's own commit said (the last try)
        if not outage and isinstance(self.storage, BatchedRDBStorage):
            # Counted in the transaction that writes the trial's final state: one commit.
            self.storage.on_finish(
                trial_id(trial), lambda conn, _state: counts.append(queue.count(conn, c, **how))
            )
        told = self._tell(tuning, trial, state, value)
        if not told:
            # Someone else finished the trial (it was reaped as lost): give the slot back if
            # the claim is still ours, so that the budget is still run in full.
            self._retry(lambda: queue.release(self.db, c, lost=True))
            return
        if outage:
            self._retry(lambda: queue.release(self.db, c, lost=True))
            return
        # Not held (Optuna's own storage): counted in its own transaction.
        counted = counts[-1] if counts else self._retry(lambda: queue.finish(self.db, c, **how))
        if not tuning.reads_history:
            release(tuning.study, trial_id(trial))  # not kept in Optuna's cache for good
        self.trials_run += 1
        log.info(
            "study %s trial %d: %s%s in %.2f s (evaluated in %.1f ms)%s",
            c.study_id,
            trial.number,
            state.name.lower(),
            f" {value}" if value is not None else "",
            time.perf_counter() - t0,
            1e3 * evaluated,
            "" if counted else " (lease had expired: not counted)",
        )

    def _evaluate(
        self, c: queue.Claim, tuning: Tuning, trial: optuna.Trial
    ) -> tuple[float | tuple[float, ...] | None, TrialState, bool]:
        """Run the objective on ``trial``: its value, its state, and whether the database
        went away meanwhile (an outage, not the candidate's fault). Never raises."""
        value: float | tuple[float, ...] | None = None
        state = TrialState.COMPLETE
        outage = False
        try:
            value = tuning.objective_fn(trial)
        except optuna.TrialPruned:
            state = TrialState.PRUNED
        except CandidateFailed:
            state = TrialState.FAIL  # the reason is on the trial already
        except DB_ERRORS as exc:
            # The database went away while the trial wrote to it: not the candidate's fault.
            # The trial is recorded as failed once the database is back, and its slot is
            # given back so that the budget is still run in full.
            state, outage = TrialState.FAIL, True
            log.warning(
                "study %s trial %d: database unavailable (%s); the slot is given back",
                c.study_id,
                trial.number,
                _line(exc),
            )
        except Exception as exc:
            # Anything else is still a recorded outcome of this trial, never a dead worker.
            state = TrialState.FAIL
            reason = f"internal error: {type(exc).__name__}: {_line(exc)}"
            log.error(
                "study %s trial %d: %s\n%s",
                c.study_id,
                trial.number,
                reason,
                traceback.format_exc(),
            )
            with contextlib.suppress(Exception):
                trial.set_user_attr(st.FAILURE, reason)
        return value, state, outage

    def _tell(
        self,
        tuning: Tuning,
        trial: optuna.Trial,
        state: TrialState,
        value: float | tuple[float, ...] | None,
    ) -> bool:
        def tell() -> None:
            if state == TrialState.COMPLETE:
                assert value is not None
                tuning.study.tell(trial, value)
            else:
                tuning.study.tell(trial, state=state)

        try:
            self._retry(tell)
        except (RuntimeError, ValueError) as exc:
            # The trial was finished by someone else: our lease expired and it was reaped
            # (Optuna: ValueError "Cannot tell a FAIL trial", or UpdateFinishedTrialError).
            log.warning("trial %d: not told (%s)", trial.number, _line(exc))
            forget(tuning.study, trial)  # what it held is not written
            return False
        return True

    @contextlib.contextmanager
    def _record_on_create(self, c: queue.Claim, created: list[int]) -> Iterator[None]:
        """Record the claim's trial in the transaction that creates it (batched storage)."""
        if not isinstance(self.storage, BatchedRDBStorage):
            yield
            return

        def record(conn: Connection, number: int) -> None:
            queue.record_trial(conn, c.id, number)
            created.append(number)

        with self.storage.on_create(record):
            yield

    @contextlib.contextmanager
    def _ask_lock(self) -> Iterator[None]:
        path = sqlite_path(self.url)
        if path is None or isinstance(self.storage, BatchedRDBStorage):
            # PostgreSQL locks the waiting trial's row itself; the batched storage pops a
            # waiting trial with one guarded UPDATE. Only Optuna's own storage on SQLite
            # (the overhead benchmark's baseline) needs the lock.
            yield
        else:
            with file_lock(path):
                yield

    # -- leases --------------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        interval = max(0.2, self.lease / 4.0)
        while not self._stop.wait(interval):
            self._check_parent()
            try:
                queue.heartbeat(self.db, self.id, self.trials_run)
                jobs.renew(self.db, self.id)
            except Exception as exc:  # the next beat retries; the lease covers a few misses
                log.warning("worker %s: heartbeat failed: %s", self.id, _line(exc))

    def _check_parent(self) -> None:
        # A dead parent's children are adopted by another process: the parent pid changes.
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            if not self._stop.is_set():
                log.info("worker %s: its server is gone; stopping after the current trial", self.id)
            self.stop()

    def _maybe_reap(self) -> None:
        now = time.monotonic()
        if now - self._last_reap < self.lease / 2.0:
            return
        self._last_reap = now
        queue.reap(self.db, self.storage, self.lease)
        _, orphans = jobs.reap(self.db, self.lease)
        for job_id in orphans:  # every chunk stored, its assembler gone
            self._assemble(job_id)

    def _retry(self, fn: Callable[[], T], *, attempts: int = 60) -> T:
        """Call ``fn``, retrying database outages with back-off (about 2 minutes in all)."""
        delay = 0.5
        for i in range(attempts):
            try:
                return fn()
            except DB_ERRORS as exc:
                if i == attempts - 1:
                    raise
                log.warning(
                    "worker %s: database error (%s); retry in %.1f s", self.id, _line(exc), delay
                )
                time.sleep(delay)
                delay = min(delay * 2, 5.0)
        raise AssertionError("unreachable")


def _line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:300] if text else type(exc).__name__


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)
