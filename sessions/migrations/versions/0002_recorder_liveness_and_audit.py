"""Recorder bookkeeping on sessions (frames stored and dropped, owner and heartbeat) and the
audit log of destructive operations.

Existing sessions get zero counts and no owner: a session the old software left running is
then judged by its start time alone (see ``sessions.repository.mark_interrupted``).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("sessions") as batch:
        batch.add_column(
            sa.Column("recorded_frames", sa.Integer(), nullable=False, server_default="0")
        )
        batch.add_column(
            sa.Column("dropped_frames", sa.Integer(), nullable=False, server_default="0")
        )
        batch.add_column(sa.Column("owner_host", sa.String(255), nullable=True))
        batch.add_column(sa.Column("owner_pid", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True))
    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("actor", sa.String(64), nullable=False),
        sa.Column("action", sa.String(32), nullable=False),
        sa.Column("subject", sa.String(64), nullable=False),
        sa.Column("details", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_audit_log"),
    )


def downgrade() -> None:
    op.drop_table("audit_log")
    with op.batch_alter_table("sessions") as batch:
        for column in ("heartbeat_at", "owner_pid", "owner_host", "dropped_frames"):
            batch.drop_column(column)
        batch.drop_column("recorded_frames")
