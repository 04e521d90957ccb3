"""Bring a database up to date when a process starts: our migrations, Optuna's tables and
the trial summaries' backfill.

Its own module because it needs the summaries (which need ``api.db``'s tables): kept out of
``api.db``, no import runs in a circle.
"""

from __future__ import annotations

import functools

from alembic import command
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.engine import Engine

from api import summaries
from api.db import DatabaseError, check_url, first_line, is_sqlite, make_engine, setup_lock
from api.migrations import VERSION_TABLE, alembic_config
from tuner import storage as st


@functools.cache
def _head() -> str | None:
    """Our migrations' head revision (read from their scripts once a process)."""
    return ScriptDirectory.from_config(alembic_config("")).get_current_head()


def _at_head(engine: Engine) -> bool:
    """Whether the database's own tables are at our head revision already (the usual case
    of every start but the first: ``command.upgrade`` would parse the migration scripts
    to find that out, 0.05-0.1 s a start)."""
    with engine.connect() as conn:
        context = MigrationContext.configure(conn, opts={"version_table": VERSION_TABLE})
        current = context.get_current_revision()
    return current is not None and current == _head()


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
            if not _at_head(engine):
                command.upgrade(alembic_config(url), "head")
            # Creating Optuna's tables here, once, rather than in each starting worker: two
            # processes creating them together fail on Optuna's own alembic_version row.
            storage = st.rdb_storage(url)
            st.index_trials(storage.engine)
            # Studies counted before the summaries table existed get theirs, once.
            summaries.backfill(engine, storage)
    except DatabaseError:
        raise
    except Exception as exc:
        raise DatabaseError(f"cannot set up database {url!r}: {first_line(exc)}") from None
    return engine
