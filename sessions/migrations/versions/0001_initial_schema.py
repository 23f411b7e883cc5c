"""The first schema: users, patients, sessions and what a session records.

Revision ID: 0001
Revises:
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TIMESTAMP = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("username", sa.String(64), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("password_hash", sa.String(255), nullable=False),
        sa.Column("created_at", TIMESTAMP, nullable=False),
        sa.CheckConstraint("role IN ('therapist', 'researcher', 'admin')", name="ck_users_role"),
        sa.PrimaryKeyConstraint("id", name="pk_users"),
        sa.UniqueConstraint("username", name="uq_users_username"),
    )
    op.create_table(
        "patients",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("code", sa.String(32), nullable=False),
        sa.Column("birth_year", sa.Integer(), nullable=True),
        sa.Column("affected_side", sa.String(8), nullable=False),
        sa.Column("impairment_notes", sa.Text(), nullable=False),
        sa.Column("height_m", sa.Float(), nullable=True),
        sa.Column("mass_kg", sa.Float(), nullable=True),
        sa.Column("created_at", TIMESTAMP, nullable=False),
        sa.CheckConstraint(
            "affected_side IN ('left', 'right', 'both', 'none')", name="ck_patients_affected_side"
        ),
        sa.CheckConstraint("birth_year BETWEEN 1900 AND 2100", name="ck_patients_birth_year"),
        sa.CheckConstraint("height_m > 0", name="ck_patients_height_m"),
        sa.CheckConstraint("mass_kg > 0", name="ck_patients_mass_kg"),
        sa.PrimaryKeyConstraint("id", name="pk_patients"),
        sa.UniqueConstraint("code", name="uq_patients_code"),
    )
    op.create_table(
        "sessions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("therapist_id", sa.Integer(), nullable=True),
        sa.Column("plant", sa.String(8), nullable=False),
        sa.Column("exoskeleton_configuration", sa.String(32), nullable=False),
        sa.Column("preset", sa.String(32), nullable=True),
        sa.Column("scenario", sa.JSON(), nullable=True),
        sa.Column("controller_kind", sa.String(32), nullable=False),
        sa.Column("controller_params", sa.JSON(), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("end_reason", sa.Text(), nullable=True),
        sa.Column("created_at", TIMESTAMP, nullable=False),
        sa.Column("started_at", TIMESTAMP, nullable=True),
        sa.Column("ended_at", TIMESTAMP, nullable=True),
        sa.Column("software_version", sa.String(32), nullable=False),
        sa.Column("telemetry_columns", sa.JSON(), nullable=True),
        sa.CheckConstraint(
            "state IN ('created', 'running', 'paused', 'completed', 'aborted', 'interrupted')",
            name="ck_sessions_state",
        ),
        sa.CheckConstraint("plant IN ('sim', 'can')", name="ck_sessions_plant"),
        sa.ForeignKeyConstraint(
            ["patient_id"],
            ["patients.id"],
            name="fk_sessions_patient_id_patients",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["therapist_id"],
            ["users.id"],
            name="fk_sessions_therapist_id_users",
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_sessions"),
    )
    op.create_index("ix_sessions_patient_id", "sessions", ["patient_id"])
    op.create_table(
        "parameter_changes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("changed_at", TIMESTAMP, nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=True),
        sa.Column("parameter", sa.String(64), nullable=False),
        sa.Column("old_value", sa.JSON(), nullable=True),
        sa.Column("new_value", sa.JSON(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("t_s", sa.Float(), nullable=True),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name="fk_parameter_changes_session_id_sessions",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["user_id"],
            ["users.id"],
            name="fk_parameter_changes_user_id_users",
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_parameter_changes"),
    )
    op.create_index("ix_parameter_changes_session_id", "parameter_changes", ["session_id"])
    op.create_table(
        "step_metrics",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("subphase", sa.Integer(), nullable=False),
        sa.Column("joint", sa.String(8), nullable=False),
        sa.Column("samples", sa.Integer(), nullable=False),
        sa.Column("t_start_s", sa.Float(), nullable=False),
        sa.Column("e_rms_deg", sa.Float(), nullable=False),
        sa.Column("tau_user_rms_nm", sa.Float(), nullable=True),
        sa.Column("tau_robot_rms_nm", sa.Float(), nullable=False),
        sa.Column("robot_stiffness_nm_per_rad", sa.Float(), nullable=False),
        sa.Column("robot_damping_nms_per_rad", sa.Float(), nullable=True),
        sa.Column("patient_stiffness_nm_per_rad", sa.Float(), nullable=True),
        sa.Column("patient_damping_nms_per_rad", sa.Float(), nullable=True),
        sa.CheckConstraint("subphase IN (1, 2)", name="ck_step_metrics_subphase"),
        sa.CheckConstraint("joint IN ('hip', 'knee', 'ankle')", name="ck_step_metrics_joint"),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name="fk_step_metrics_session_id_sessions",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_step_metrics"),
        sa.UniqueConstraint(
            "session_id", "step", "subphase", "joint", name="uq_step_metrics_session_step"
        ),
    )
    op.create_table(
        "safety_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("t_s", sa.Float(), nullable=False),
        sa.Column("occurred_at", TIMESTAMP, nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("joint", sa.String(8), nullable=True),
        sa.Column("value", sa.Float(), nullable=True),
        sa.Column("limit", sa.Float(), nullable=True),
        sa.Column("message", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name="fk_safety_events_session_id_sessions",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_safety_events"),
    )
    op.create_index("ix_safety_events_session_id", "safety_events", ["session_id"])
    op.create_table(
        "telemetry_chunks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("t_start_s", sa.Float(), nullable=False),
        sa.Column("t_end_s", sa.Float(), nullable=False),
        sa.Column("frames", sa.Integer(), nullable=False),
        sa.Column("columns", sa.Integer(), nullable=False),
        sa.Column("encoding", sa.String(8), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name="fk_telemetry_chunks_session_id_sessions",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_telemetry_chunks"),
        sa.UniqueConstraint("session_id", "seq", name="uq_telemetry_chunks_session_seq"),
    )


def downgrade() -> None:
    for table in (
        "telemetry_chunks",
        "safety_events",
        "step_metrics",
        "parameter_changes",
        "sessions",
        "patients",
        "users",
    ):
        op.drop_table(table)
