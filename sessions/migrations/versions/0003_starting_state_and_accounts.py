"""A session's ``starting`` state (its loop is warming up; the e-stop already reaches it) and
accounts that can be disabled and whose tokens can be revoked (``token_version``).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_OLD_STATES = ("created", "running", "paused", "completed", "aborted", "interrupted")
_NEW_STATES = ("created", "starting", "running", "paused", "completed", "aborted", "interrupted")


def _states(values: tuple[str, ...]) -> str:
    return "state IN (" + ", ".join(f"'{v}'" for v in values) + ")"


def _replace_state_check(values: tuple[str, ...]) -> None:
    """Drop the state CHECK and write it anew, under the name 0001 gave it (0001 passed
    ``ck_sessions_state`` through the naming convention, which prefixed it once more)."""
    name = op.f("ck_sessions_ck_sessions_state")
    with op.batch_alter_table("sessions") as batch:
        batch.drop_constraint(name, type_="check")
        batch.create_check_constraint(name, _states(values))


def upgrade() -> None:
    _replace_state_check(_NEW_STATES)
    with op.batch_alter_table("users") as batch:
        batch.add_column(
            sa.Column("disabled", sa.Boolean(), nullable=False, server_default=sa.false())
        )
        batch.add_column(
            sa.Column("token_version", sa.Integer(), nullable=False, server_default="0")
        )


def downgrade() -> None:
    with op.batch_alter_table("users") as batch:
        batch.drop_column("token_version")
        batch.drop_column("disabled")
    op.execute("UPDATE sessions SET state = 'aborted' WHERE state = 'starting'")
    _replace_state_check(_OLD_STATES)
