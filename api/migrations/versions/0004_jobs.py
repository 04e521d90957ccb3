"""Jobs: simulations and certifications run by the workers, in chunks with leases.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from api.db import UTCDateTime

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "sdre_jobs",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("priority", sa.Integer, nullable=False),
        sa.Column("owner", sa.String(32), nullable=False),
        sa.Column("spec", sa.JSON, nullable=False),
        sa.Column("n_chunks", sa.Integer, nullable=False),
        sa.Column("chunks_done", sa.Integer, nullable=False),
        sa.Column("total", sa.Integer, nullable=False),
        sa.Column("done", sa.Integer, nullable=False),
        sa.Column("result", sa.JSON, nullable=True),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("created_at", UTCDateTime, nullable=False),
        sa.Column("started_at", UTCDateTime, nullable=True),
        sa.Column("finished_at", UTCDateTime, nullable=True),
        sa.Column("updated_at", UTCDateTime, nullable=False),
    )
    op.create_index("ix_sdre_jobs_state_priority", "sdre_jobs", ["state", "priority", "id"])
    op.create_index("ix_sdre_jobs_owner", "sdre_jobs", ["owner"])
    op.create_table(
        "sdre_job_chunks",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column(
            "job_id", sa.Integer, sa.ForeignKey("sdre_jobs.id", ondelete="CASCADE"), nullable=False
        ),
        sa.Column("index", sa.Integer, nullable=False),
        sa.Column("lo", sa.Integer, nullable=False),
        sa.Column("hi", sa.Integer, nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("worker", sa.String(100), nullable=True),
        sa.Column("attempts", sa.Integer, nullable=False),
        sa.Column("claimed_at", UTCDateTime, nullable=True),
        sa.Column("heartbeat_at", UTCDateTime, nullable=True),
        sa.Column("result", sa.JSON, nullable=True),
    )
    op.create_index("ix_sdre_job_chunks_job", "sdre_job_chunks", ["job_id", "index"], unique=True)
    op.create_index(
        "ix_sdre_job_chunks_state_heartbeat", "sdre_job_chunks", ["state", "heartbeat_at"]
    )


def downgrade() -> None:
    op.drop_index("ix_sdre_job_chunks_state_heartbeat", table_name="sdre_job_chunks")
    op.drop_index("ix_sdre_job_chunks_job", table_name="sdre_job_chunks")
    op.drop_table("sdre_job_chunks")
    op.drop_index("ix_sdre_jobs_owner", table_name="sdre_jobs")
    op.drop_index("ix_sdre_jobs_state_priority", table_name="sdre_jobs")
    op.drop_table("sdre_jobs")
