"""Fixtures of the service's tests: a real database per test, the app, in-process workers.

Every test gets a fresh database, once on each backend (one suite, parametrized): a SQLite file
under ``tmp_path``, and a new database on the session's PostgreSQL server (tests/pg.py). A test
that starts the app (``client``) gets its database already set up as the app's first start
leaves an empty one (our migrations, Optuna's tables): a copy of one set up once per test
process, since setting up was half of an app's start in every such test (0.065 -> 0.032 s on
SQLite, 0.16 -> 0.10 s on PostgreSQL, measured 2026-12-24). Tests of the setup itself
(``test_migrations``) do not take ``client`` and get an empty database.
"""

from __future__ import annotations

import sqlite3
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from api.app import create_app
from api.settings import Settings
from api.worker import Worker

BACKENDS = ["sqlite", "postgresql"]

#: A study small enough to finish in a second or two: station keeping cut to 5 s.
SMALL: dict[str, Any] = {
    "scenarios": ["station"],
    "sampler": "random",
    "n_trials": 4,
    "seed": 0,
    "duration": 5.0,
}


def _set_up(url: str) -> None:
    """Set ``url`` up as the app's start does, and close every connection to it."""
    import gc

    from api.migrate import init_db

    init_db(url).dispose()
    gc.collect()  # Optuna's storage made in the set-up, and its pool


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A SQLite file set up once for this test process."""
    path = tmp_path_factory.mktemp("template") / "template.db"
    _set_up(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def pg_template(pg_server: Any) -> str:
    """A PostgreSQL database set up once for this test process, copied by ``CREATE DATABASE
    ... TEMPLATE`` (a file copy on the server)."""
    name = f"tmpl_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(pg_server.url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    _set_up(sa.engine.make_url(pg_server.url).set(database=name).render_as_string(False))
    with admin.connect() as c:
        # Optuna's storage made in the set-up may still hold pooled connections, and a
        # template with a session open cannot be copied.
        c.execute(
            sa.text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"),
            {"n": name},
        )
    admin.dispose()
    return name


def _pg_database(base: str, template: str | None = None) -> Iterator[str]:
    name = f"t_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(
            sa.text(f'CREATE DATABASE "{name}"' + (f' TEMPLATE "{template}"' if template else ""))
        )
    url = sa.engine.make_url(base).set(database=name).render_as_string(hide_password=False)
    try:
        yield url
    finally:
        with admin.connect() as c:
            c.execute(
                sa.text(
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"
                ),
                {"n": name},
            )
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh database: empty, or set up as the app's start leaves it where the test starts
    the app (``client``)."""
    set_up = "client" in request.fixturenames
    if request.param == "sqlite":
        path = tmp_path / "sdre-tune.db"
        if set_up:
            # SQLite's backup API: a consistent copy of the template, WAL pages included.
            src = sqlite3.connect(request.getfixturevalue("sqlite_template"))
            dst = sqlite3.connect(path)
            with dst:
                src.backup(dst)
            dst.close()
            src.close()
        yield f"sqlite:///{path}"
    else:
        template = request.getfixturevalue("pg_template") if set_up else None
        yield from _pg_database(request.getfixturevalue("pg_server").url, template)


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    """The app on ``db_url`` without a token."""
    with TestClient(create_app(Settings(db_url=db_url)), raise_server_exceptions=False) as c:
        yield c


def run_worker(db_url: str, **kwargs: Any) -> int:
    """Run one in-process worker until no study has work left; returns trials run."""
    return Worker(db_url, poll=0.1, **kwargs).run(exit_when_idle=True)


def post_study(client: TestClient, name: str = "s1", **overrides: Any) -> dict[str, Any]:
    """Create a small study; asserts the 201."""
    r = client.post("/api/v1/studies", json={"name": name, **SMALL, **overrides})
    assert r.status_code == 201, r.text
    body: dict[str, Any] = r.json()
    return body
