"""Alembic migrations of the service's tables (``sdre_*``), applied on start.

Our version table is ``sdre_alembic_version``: Optuna keeps its own ``alembic_version``
in the same database. ``alembic -c api/migrations/alembic.ini revision -m ...`` makes a new
revision from a source checkout.
"""

from __future__ import annotations

from pathlib import Path

from alembic.config import Config

HERE = Path(__file__).resolve().parent
VERSION_TABLE = "sdre_alembic_version"


def alembic_config(url: str) -> Config:
    """An Alembic configuration for ``url`` without an ini file (the URL is not interpolated)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(HERE))
    cfg.attributes["url"] = url
    return cfg
