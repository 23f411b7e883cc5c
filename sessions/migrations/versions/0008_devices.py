"""Devices: a ``devices`` table (one exoskeleton or simulated one per row, of one site: its
plant, CAN wiring, node ids and installation limits) and the device of every session.

The server creates a device ``default`` at its first start from the installation's
settings (``EXOTUTOR_PLANT``, ``EXOTUTOR_CAN_*`` and the limit settings become its own); the
migration cannot read them, so existing sessions keep no device (``device_id`` NULL).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-23
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "devices",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("site_id", sa.Integer(), nullable=False),
        sa.Column("plant", sa.String(16), nullable=False),
        sa.Column("interface", sa.String(32), nullable=True),
        sa.Column("channel", sa.String(64), nullable=True),
        sa.Column("node_ids", sa.JSON(), nullable=False),
        sa.Column("limits", sa.JSON(), nullable=False),
        sa.Column("owner_host", sa.String(255), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "plant IN ('sim', 'can', 'can-emulator')", name=op.f("ck_devices_plant")
        ),
        sa.ForeignKeyConstraint(
            ["site_id"], ["sites.id"], name="fk_devices_site_id_sites", ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_devices"),
        sa.UniqueConstraint("name", name="uq_devices_name"),
    )
    op.create_index("ix_devices_site_id", "devices", ["site_id"])
    with op.batch_alter_table("sessions") as batch:
        batch.add_column(sa.Column("device_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(
            "fk_sessions_device_id_devices", "devices", ["device_id"], ["id"], ondelete="RESTRICT"
        )
        batch.create_index("ix_sessions_device_id", ["device_id"])


def downgrade() -> None:
    with op.batch_alter_table("sessions") as batch:
        batch.drop_index("ix_sessions_device_id")
        batch.drop_constraint("fk_sessions_device_id_devices", type_="foreignkey")
        batch.drop_column("device_id")
    op.drop_index("ix_devices_site_id", table_name="devices")
    op.drop_table("devices")
