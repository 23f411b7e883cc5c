"""Sites and membership: a ``sites`` table, a user ↔ site membership (with what it adds in
that site: ``member``, ``therapist`` or ``admin``), and the one site of every patient.

Existing data moves to a site called ``default``: every user becomes a member of it, every
patient belongs to it, so a server upgraded from one site behaves as before.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-23
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

DEFAULT_SITE = "default"


def upgrade() -> None:
    sites = op.create_table(
        "sites",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_sites"),
        sa.UniqueConstraint("name", name="uq_sites_name"),
    )
    op.create_table(
        "site_members",
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("site_id", sa.Integer(), nullable=False),
        sa.Column("role", sa.String(16), nullable=False, server_default="member"),
        sa.CheckConstraint(
            "role IN ('member', 'therapist', 'admin')", name=op.f("ck_site_members_role")
        ),
        sa.ForeignKeyConstraint(
            ["user_id"], ["users.id"], name="fk_site_members_user_id_users", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["site_id"], ["sites.id"], name="fk_site_members_site_id_sites", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("user_id", "site_id", name="pk_site_members"),
    )
    op.create_index("ix_site_members_site_id", "site_members", ["site_id"])
    now = datetime.now(UTC)
    bind = op.get_bind()
    stamp = now.replace(tzinfo=None) if bind.dialect.name == "sqlite" else now
    op.bulk_insert(sites, [{"name": DEFAULT_SITE, "created_at": stamp}])
    site_id = bind.execute(
        sa.text("SELECT id FROM sites WHERE name = :name"), {"name": DEFAULT_SITE}
    ).scalar_one()
    bind.execute(
        sa.text(
            "INSERT INTO site_members (user_id, site_id, role) "
            "SELECT id, :site, 'member' FROM users"
        ),
        {"site": site_id},
    )
    with op.batch_alter_table("patients") as batch:
        batch.add_column(sa.Column("site_id", sa.Integer(), nullable=True))
    bind.execute(sa.text("UPDATE patients SET site_id = :site"), {"site": site_id})
    with op.batch_alter_table("patients") as batch:
        batch.alter_column("site_id", existing_type=sa.Integer(), nullable=False)
        batch.create_foreign_key(
            "fk_patients_site_id_sites", "sites", ["site_id"], ["id"], ondelete="RESTRICT"
        )
        batch.create_index("ix_patients_site_id", ["site_id"])


def downgrade() -> None:
    with op.batch_alter_table("patients") as batch:
        batch.drop_index("ix_patients_site_id")
        batch.drop_constraint("fk_patients_site_id_sites", type_="foreignkey")
        batch.drop_column("site_id")
    op.drop_index("ix_site_members_site_id", table_name="site_members")
    op.drop_table("site_members")
    op.drop_table("sites")
