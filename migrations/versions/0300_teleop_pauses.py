"""a teleoperated demonstration's stand-stills (reload, reconnect, take-over, pause)

Revision ID: 0300
Revises: 0600
Create Date: 2026-12-15 02:00:00

A resumed demonstration waits for the participant's "Continue"; each such wait is one row,
so the analysis can tell the clock of a demonstration from the time it stood still.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0300"
down_revision: str | None = "0600"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "teleop_pauses",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("trajectory_id", sa.Integer(), nullable=False),
        sa.Column("t", sa.Integer(), nullable=False),
        sa.Column("paused_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("resumed_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("seconds", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(
            ["trajectory_id"],
            ["trajectories.id"],
            name=op.f("fk_teleop_pauses_trajectory_id_trajectories"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_teleop_pauses")),
    )
    op.create_index(
        op.f("ix_teleop_pauses_trajectory_id"), "teleop_pauses", ["trajectory_id"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_teleop_pauses_trajectory_id"), table_name="teleop_pauses")
    op.drop_table("teleop_pauses")
