"""policy weights in the database (content-addressed) and job retry back-off

Revision ID: 0400
Revises: 0300
Create Date: 2026-12-15 01:40:00

Weights used to be files on the training worker's disk, named in `policies.weights_path`
(and `weights_blob`, a column nothing wrote). They now live in `policy_weights`, keyed by
their SHA-256, so a worker on another host hands a policy to the web servers through the
database alone. The upgrade moves every blob, and every weights file this host can read
and whose content matches the row's hash, into the table and clears the path; a row whose
file is elsewhere keeps its path (the readers fall back to it).

Jobs gain `retry_backoff_s` (the protocol's base back-off) and `not_before` (a retry
waiting out its back-off is not claimed before then).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import sqlalchemy as sa
from alembic import op

revision: str = "0400"
down_revision: str | None = "0300"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_policies = sa.table(
    "policies",
    sa.column("id", sa.Integer()),
    sa.column("weights_path", sa.Text()),
    sa.column("weights_blob", sa.LargeBinary()),
    sa.column("weights_sha256", sa.String()),
)
_weights = sa.table(
    "policy_weights",
    sa.column("sha256", sa.String()),
    sa.column("size_bytes", sa.Integer()),
    sa.column("data", sa.LargeBinary()),
    sa.column("created_at", sa.DateTime(timezone=True)),
)


def _readable(path: str | None, sha: str) -> bytes | None:
    if not path:
        return None
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    return data if hashlib.sha256(data).hexdigest() == sha else None


def upgrade() -> None:
    op.create_table(
        "policy_weights",
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("size_bytes", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("sha256", name=op.f("pk_policy_weights")),
    )
    conn = op.get_bind()
    stored: set[str] = set()
    rows = conn.execute(
        sa.select(
            _policies.c.id,
            _policies.c.weights_path,
            _policies.c.weights_blob,
            _policies.c.weights_sha256,
        )
    ).all()
    for pid, path, blob, sha in rows:
        data = blob if blob is not None else _readable(path, sha)
        if data is None:
            continue
        if sha not in stored:
            conn.execute(
                _weights.insert().values(
                    sha256=sha, size_bytes=len(data), data=data, created_at=sa.func.now()
                )
            )
            stored.add(sha)
        conn.execute(_policies.update().where(_policies.c.id == pid).values(weights_path=None))
    with op.batch_alter_table("policies") as batch:
        batch.drop_column("weights_blob")
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(
            sa.Column(
                "retry_backoff_s",
                sa.Float(),
                server_default=sa.text("5"),
                nullable=False,
            )
        )
        batch.add_column(sa.Column("not_before", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    """Weights go back into `policies.weights_blob` (what the older exports read)."""
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("not_before")
        batch.drop_column("retry_backoff_s")
    with op.batch_alter_table("policies") as batch:
        batch.add_column(sa.Column("weights_blob", sa.LargeBinary(), nullable=True))
    conn = op.get_bind()
    for sha, data in conn.execute(sa.select(_weights.c.sha256, _weights.c.data)).all():
        conn.execute(
            _policies.update().where(_policies.c.weights_sha256 == sha).values(weights_blob=data)
        )
    op.drop_table("policy_weights")
