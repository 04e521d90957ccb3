"""Bring a database up to date when a process starts: our migrations, Optuna's tables and
the trial summaries' backfill.

Its own module because it needs the summaries (which need ``api.db``'s tables): kept out of
``api.db``, no import runs in a circle.
"""

from __future__ import annotations

import optuna
from alembic import command
from sqlalchemy.engine import Engine

from api import summaries
from api.db import DatabaseError, check_url, first_line, is_sqlite, make_engine, setup_lock
from api.migrations import alembic_config
from tuner import storage as st
from tuner.storage import engine_options


def init_db(url: str) -> Engine:
    """Bring the database on ``url`` up to date: our migrations and Optuna's tables.

    Safe to call from several processes at once (see ``setup_lock``); returns our engine.

    Raises
    ------
    DatabaseError
        The URL is unusable or the server cannot be reached.
    """
    url = check_url(url)
    engine = make_engine(url)
    try:
        with setup_lock(url, engine):
            if is_sqlite(url):
                with engine.connect() as conn:
                    # WAL is a property of the file: set once, every connection then uses it.
                    conn.exec_driver_sql("PRAGMA journal_mode=WAL")
            command.upgrade(alembic_config(url), "head")
            # Creating Optuna's tables here, once, rather than in each starting worker: two
            # processes creating them together fail on Optuna's own alembic_version row.
            storage = optuna.storages.RDBStorage(url, engine_kwargs=engine_options(url))
            st.index_trials(storage.engine)
            # Studies counted before the summaries table existed get theirs, once.
            summaries.backfill(engine, storage)
    except DatabaseError:
        raise
    except Exception as exc:
        raise DatabaseError(f"cannot set up database {url!r}: {first_line(exc)}") from None
    return engine
