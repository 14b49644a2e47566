"""steps and labels carry their timing: latency as a recorded covariate

Revision ID: 0600
Revises: 0500
Create Date: 2026-12-15 02:10:00

Per step: the frame the browser was showing when it sent the command, the server's
receive / send instants and time spent on the step, the round trip the browser measured
for it (echoed sequence numbers) and when the browser displayed the step's frame. Per
label: how long after its frame was shown the label was given. All nullable: robot steps
and rows stored before this revision have none.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0600"
down_revision: str | None = "0500"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

STEP_COLUMNS = (
    ("client_frame_t", sa.Integer()),
    ("server_received_at", sa.DateTime(timezone=True)),
    ("server_step_ms", sa.Float()),
    ("server_sent_at", sa.DateTime(timezone=True)),
    ("round_trip_ms", sa.Float()),
    ("frame_displayed_ms", sa.Float()),
)


def upgrade() -> None:
    with op.batch_alter_table("steps") as batch:
        for name, kind in STEP_COLUMNS:
            batch.add_column(sa.Column(name, kind, nullable=True))
    with op.batch_alter_table("labels") as batch:
        batch.add_column(sa.Column("frame_delay_ms", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("labels") as batch:
        batch.drop_column("frame_delay_ms")
    with op.batch_alter_table("steps") as batch:
        for name, _ in reversed(STEP_COLUMNS):
            batch.drop_column(name)
