"""Trial numbers from the batched storage: Optuna's numbers, without counting the study.

``BatchedRDBStorage`` numbers a new trial by the study's largest number + 1 (one index
probe) where Optuna counts the trials before it (a scan of the study's rows in every
``ask``). These tests hold it to Optuna's rule, on both databases: each trial's number is
the count of its study's trials created before it, through interleaved studies, enqueued
trials (numbered by Optuna itself) and processes asking at once.
"""

from __future__ import annotations

import multiprocessing
import time

import optuna
import sqlalchemy as sa

from tuner import storage as st
from tuner.optuna_adapter.batched import BatchedRDBStorage

optuna.logging.set_verbosity(optuna.logging.ERROR)


def _counted(url: str) -> dict[int, tuple[int, int]]:
    """trial_id -> (its number, Optuna's count of the study's trials before it)."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as c:
            rows = c.execute(
                sa.text(
                    "SELECT t.trial_id, t.number, (SELECT count(*) FROM trials p"
                    " WHERE p.study_id = t.study_id AND p.trial_id < t.trial_id)"
                    " FROM trials t"
                )
            ).all()
    finally:
        engine.dispose()
    return {tid: (number, before) for tid, number, before in rows}


def test_numbers_are_optunas_count_across_studies_and_enqueued_trials(db_url: str) -> None:
    storage = BatchedRDBStorage(db_url)
    st.index_trials(storage.engine)
    a = optuna.create_study(study_name="a", storage=storage)
    b = optuna.create_study(study_name="b", storage=storage)
    for i in range(12):
        study = a if i % 3 else b  # the studies' trials interleave in id
        if i % 4 == 0:
            study.enqueue_trial({"x": 0.5})  # a template: Optuna's own numbering
        t = study.ask()
        t.suggest_float("x", 0.0, 1.0)
        study.tell(t, float(i))
    counted = _counted(db_url)
    assert len(counted) == 12
    assert all(number == before for number, before in counted.values()), counted
    assert sorted(t.number for t in a.trials) == list(range(len(a.trials)))
    assert sorted(t.number for t in b.trials) == list(range(len(b.trials)))
    storage.engine.dispose()


def _ask(url: str, n: int, start: float) -> None:
    storage = BatchedRDBStorage(url)
    study = optuna.load_study(study_name="race", storage=storage)
    time.sleep(max(0.0, start - time.time()))  # all processes ask at once
    for _ in range(n):
        t = study.ask()
        study.tell(t, 0.0)


def test_processes_asking_at_once_get_distinct_consecutive_numbers(db_url: str) -> None:
    # Optuna holds the study's row locked (PostgreSQL) or the writer lock (SQLite) from a new
    # trial's insert to its number; the largest-number rule relies on that, as the count did.
    optuna.create_study(study_name="race", storage=db_url)
    ctx = multiprocessing.get_context("spawn")
    start = time.time() + 4.0
    procs = [ctx.Process(target=_ask, args=(db_url, 25, start)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    counted = _counted(db_url)
    assert sorted(number for number, _ in counted.values()) == list(range(75))
    assert all(number == before for number, before in counted.values())
