"""Alembic environment: migrate the ``sdre_*`` tables on the URL the service passes in."""

from __future__ import annotations

from alembic import context

from api.db import Base, make_engine
from api.migrations import VERSION_TABLE

config = context.config
url = config.attributes.get("url") or config.get_main_option("sqlalchemy.url")
if not url:
    raise RuntimeError("no database URL given to the migrations")


def _ours(name: str | None, type_: str, parent: object) -> bool:
    return type_ != "table" or (name or "").startswith("sdre_")


engine = make_engine(url)
with engine.connect() as connection:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        version_table=VERSION_TABLE,
        # Only our tables: Optuna's live in the same database and are Optuna's to migrate.
        include_name=_ours,
        render_as_batch=True,  # SQLite alters tables by copying them
    )
    with context.begin_transaction():
        context.run_migrations()
engine.dispose()
