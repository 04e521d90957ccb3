"""Initial tables: studies, claims (leases) and workers.

Revision ID: 0001
Revises:
Create Date: 2026-12-14
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from api.db import UTCDateTime

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "sdre_studies",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("name", sa.String(100), nullable=False, unique=True),
        sa.Column("spec", sa.JSON, nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("n_trials", sa.Integer, nullable=False),
        sa.Column("n_claimed", sa.Integer, nullable=False),
        sa.Column("n_done", sa.Integer, nullable=False),
        sa.Column("n_complete", sa.Integer, nullable=False),
        sa.Column("n_pruned", sa.Integer, nullable=False),
        sa.Column("n_failed", sa.Integer, nullable=False),
        sa.Column("n_lost", sa.Integer, nullable=False),
        sa.Column("best_value", sa.Float, nullable=True),
        sa.Column("best_trial", sa.Integer, nullable=True),
        sa.Column("paper_value", sa.Float, nullable=True),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("created_at", UTCDateTime, nullable=False),
        sa.Column("started_at", UTCDateTime, nullable=True),
        sa.Column("finished_at", UTCDateTime, nullable=True),
        sa.Column("updated_at", UTCDateTime, nullable=False),
    )
    op.create_index("ix_sdre_studies_state", "sdre_studies", ["state"])
    op.create_table(
        "sdre_claims",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column(
            "study_id",
            sa.Integer,
            sa.ForeignKey("sdre_studies.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("worker", sa.String(100), nullable=False),
        sa.Column("trial_number", sa.Integer, nullable=True),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("claimed_at", UTCDateTime, nullable=False),
        sa.Column("heartbeat_at", UTCDateTime, nullable=False),
    )
    op.create_index("ix_sdre_claims_state_heartbeat", "sdre_claims", ["state", "heartbeat_at"])
    op.create_table(
        "sdre_workers",
        sa.Column("id", sa.String(100), primary_key=True),
        sa.Column("host", sa.String(255), nullable=False),
        sa.Column("pid", sa.Integer, nullable=False),
        sa.Column("started_at", UTCDateTime, nullable=False),
        sa.Column("heartbeat_at", UTCDateTime, nullable=False),
        sa.Column("trials_done", sa.Integer, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("sdre_workers")
    op.drop_index("ix_sdre_claims_state_heartbeat", "sdre_claims")
    op.drop_table("sdre_claims")
    op.drop_index("ix_sdre_studies_state", "sdre_studies")
    op.drop_table("sdre_studies")
