"""Schema migrations: applied on start, idempotent, concurrent-safe, and in step with the models."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from api.db import Base, is_sqlite
from api.migrate import init_db
from api.migrations import VERSION_TABLE, alembic_config

OURS = {
    "sdre_studies",
    "sdre_claims",
    "sdre_workers",
    "sdre_trial_summaries",
    "sdre_jobs",
    "sdre_job_chunks",
}


def _tables(url: str) -> set[str]:
    return set(sa.inspect(sa.create_engine(url)).get_table_names())


def test_init_creates_ours_and_optunas_tables(db_url: str) -> None:
    engine = init_db(db_url)
    tables = _tables(db_url)
    assert tables >= OURS | {VERSION_TABLE, "alembic_version", "studies", "trials"}
    with engine.connect() as c:
        assert c.scalar(sa.text(f"SELECT version_num FROM {VERSION_TABLE}")) == "0004"
        if is_sqlite(db_url):
            assert c.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    init_db(db_url)  # a second start changes nothing
    assert _tables(db_url) == tables


def test_models_match_the_migrations(db_url: str) -> None:
    engine = init_db(db_url)
    with engine.connect() as c:
        ctx = MigrationContext.configure(
            c,
            opts={
                "include_name": lambda name, type_, _p: (
                    type_ != "table" or (name or "").startswith("sdre_")
                ),
                "version_table": VERSION_TABLE,
            },
        )
        diff = compare_metadata(ctx, Base.metadata)
    assert diff == [], diff


def test_downgrade_leaves_optunas_tables(db_url: str) -> None:
    init_db(db_url)
    command.downgrade(alembic_config(db_url), "base")
    tables = _tables(db_url)
    assert not (tables & OURS) and {"studies", "trials", "alembic_version"} <= tables
    command.upgrade(alembic_config(db_url), "head")
    assert _tables(db_url) >= OURS


def test_processes_starting_together_on_a_new_database(db_url: str, tmp_path: Path) -> None:
    code = "import sys; from api.migrate import init_db; init_db(sys.argv[1])"
    procs = [
        subprocess.Popen([sys.executable, "-c", code, db_url], stderr=subprocess.PIPE, text=True)
        for _ in range(4)
    ]
    errs = [p.communicate(timeout=120)[1] for p in procs]
    assert all(p.returncode == 0 for p in procs), errs
    assert _tables(db_url) >= OURS
