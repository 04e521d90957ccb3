"""Trial summaries (what the pages need of each finished trial) and the paper trial's number.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from api.db import UTCDateTime

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

TABLE = "sdre_trial_summaries"


def upgrade() -> None:
    op.create_table(
        TABLE,
        sa.Column(
            "study_id",
            sa.Integer,
            sa.ForeignKey("sdre_studies.id", ondelete="CASCADE"),
            primary_key=True,
        ),
        sa.Column("number", sa.Integer, primary_key=True),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("counted", sa.String(8), nullable=False),
        sa.Column("value", sa.Float, nullable=True),
        sa.Column("value2", sa.Float, nullable=True),
        sa.Column("paper", sa.Boolean, nullable=False),
        sa.Column("improved", sa.Boolean, nullable=False),
        sa.Column("front", sa.Boolean, nullable=False),
        sa.Column("level", sa.SmallInteger, nullable=False),
        sa.Column("weights", sa.JSON, nullable=True),
        sa.Column("finished_at", UTCDateTime, nullable=False),
    )
    op.create_index(f"ix_{TABLE}_level", TABLE, ["study_id", "level", "seq"])
    op.create_index(f"ix_{TABLE}_value", TABLE, ["study_id", "counted", "value"])
    op.create_index(f"ix_{TABLE}_marks", TABLE, ["study_id", "improved", "seq"])
    with op.batch_alter_table("sdre_studies") as batch:
        batch.add_column(sa.Column("paper_trial", sa.Integer, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("sdre_studies") as batch:
        batch.drop_column("paper_trial")
    for name in ("marks", "value", "level"):
        op.drop_index(f"ix_{TABLE}_{name}", table_name=TABLE)
    op.drop_table(TABLE)
