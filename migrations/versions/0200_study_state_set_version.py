"""studies record the simulator's initial-state set they draw from

Revision ID: 0200
Revises: 0100
Create Date: 2026-12-13 11:35:00

Studies created before this revision drew their initial states from
`singulation-states-v1`, which is what the server default records for them.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0200"
down_revision: str | None = "0100"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "studies",
        sa.Column(
            "state_set_version",
            sa.String(length=64),
            server_default=sa.text("'singulation-states-v1'"),
            nullable=False,
        ),
    )


def downgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.drop_column("state_set_version")
