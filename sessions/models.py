"""The tables of the session store (SQLAlchemy 2.0 typed declarative models).

Units follow the column names (``_deg``, ``_nm``, ``_nm_per_rad``, ``_s``); angles and torques
are in the control core's model convention (:mod:`controller.model.conventions`). Times of day are
timezone-aware UTC; ``t_s`` columns are seconds of session time as the loop counts it.

Every child row of a session is deleted with it (``ON DELETE CASCADE``, which SQLite honours
because :mod:`sessions.db` turns foreign keys on); the audit log has no foreign keys on
purpose, so it outlives what it talks about.

Changing a table means a new Alembic revision in ``sessions/migrations/versions``: a test
checks that the migrated schema equals these models on SQLite and PostgreSQL.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    CheckConstraint,
    DateTime,
    Dialect,
    Float,
    ForeignKey,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    false,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from sessions.state import SessionState

ROLES = ("therapist", "researcher", "admin")
SITE_ROLES = ("member", "therapist", "admin")
"""What a membership adds in its site: ``member`` (the account's role, nothing more),
``therapist`` (a researcher also sees the site's patients' notes and free text), ``admin``
(manages the site's users and reads its audit log)."""
DEFAULT_SITE = "default"
"""The site the migration puts existing users and patients into."""
SIDES = ("left", "right", "both", "none")
PLANTS = ("sim", "can")
DEVICE_PLANTS = ("sim", "can", "can-emulator")
"""What drives a device's joints: the simulator, real CANopen drives, or emulated ones."""
DEFAULT_DEVICE = "default"
"""The device the server creates at its first start from the installation's settings."""
STATES = tuple(s.value for s in SessionState)

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
"""Constraint names, fixed so migrations can refer to them on every backend."""


def utcnow() -> datetime:
    """Now, timezone-aware UTC (what every timestamp column stores)."""
    return datetime.now(UTC)


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend.

    PostgreSQL keeps ``timestamptz``; SQLite has no time zones, so the value is stored as UTC
    and given its zone back when read. A naive datetime is refused: it is ambiguous.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"timestamp {value!r} has no time zone: use UTC (datetime.now(UTC))")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map: ClassVar[dict[Any, Any]] = {datetime: UTCDateTime, dict[str, Any]: JSON}


class User(Base):
    """A person who logs in: runs sessions (therapist), reads data (researcher), or both."""

    __tablename__ = "users"
    __table_args__ = (CheckConstraint(_in("role", ROLES), name="role"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    disabled: Mapped[bool] = mapped_column(default=False, server_default=false())
    """A disabled account cannot log in, and its tokens stop working at once."""
    token_version: Mapped[int] = mapped_column(default=0, server_default="0")
    """Part of every token; raised by a logout, a password change or a disable (revocation)."""


class Site(Base):
    """A clinic, ward or lab: patients belong to one, users are members of several.

    What a user may see of patients, sessions, reports and sockets is bounded by the sites
    they are members of (the global ``admin`` role sees every site).
    """

    __tablename__ = "sites"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class SiteMember(Base):
    """A user's membership of a site, with what it adds there (:data:`SITE_ROLES`)."""

    __tablename__ = "site_members"
    __table_args__ = (CheckConstraint(_in("role", SITE_ROLES), name="role"),)

    user_id: Mapped[int] = mapped_column(
        ForeignKey("users.id", ondelete="CASCADE"), primary_key=True
    )
    site_id: Mapped[int] = mapped_column(
        ForeignKey("sites.id", ondelete="CASCADE"), primary_key=True, index=True
    )
    role: Mapped[str] = mapped_column(String(16), default="member", server_default="member")

    site: Mapped[Site] = relationship()


class Patient(Base):
    """A patient, known to the store only by a pseudonymous code (no name is ever stored)."""

    __tablename__ = "patients"
    __table_args__ = (
        CheckConstraint(_in("affected_side", SIDES), name="affected_side"),
        CheckConstraint("birth_year BETWEEN 1900 AND 2100", name="birth_year"),
        CheckConstraint("height_m > 0", name="height_m"),
        CheckConstraint("mass_kg > 0", name="mass_kg"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    birth_year: Mapped[int | None]
    affected_side: Mapped[str] = mapped_column(String(8), default="none")
    impairment_notes: Mapped[str] = mapped_column(Text, default="")
    height_m: Mapped[float | None] = mapped_column(Float)
    mass_kg: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="RESTRICT"), index=True)
    """The one site the patient belongs to (who may see them: :mod:`backend.scope`)."""

    site: Mapped[Site] = relationship()
    sessions: Mapped[list[TherapySession]] = relationship(
        back_populates="patient", passive_deletes=True, order_by="TherapySession.id"
    )


class Device(Base):
    """One exoskeleton (or a simulated one) of a site: its plant, its CAN wiring and its
    installation limits (key/values of the server's limit settings; a key not named: the
    server's own). One live session per device that moves drives (:mod:`backend.admission`).

    ``owner_host`` names the server the device is wired to (several servers on one database
    may each own some); None: any.
    """

    __tablename__ = "devices"
    __table_args__ = (CheckConstraint(_in("plant", DEVICE_PLANTS), name="plant"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="RESTRICT"), index=True)
    plant: Mapped[str] = mapped_column(String(16))
    interface: Mapped[str | None] = mapped_column(String(32))
    channel: Mapped[str | None] = mapped_column(String(64))
    node_ids: Mapped[dict[str, Any]] = mapped_column(default=dict)
    """Drive node id per actuated joint, e.g. ``{"knee": 2}`` (empty: the drive defaults)."""
    limits: Mapped[dict[str, Any]] = mapped_column(default=dict)
    """Installation limits of this device, by the server setting's name (e.g.
    ``{"velocity_limit_rad_s": 8.0, "torque_limit_nm": {"knee": 40.0}}``)."""
    owner_host: Mapped[str | None] = mapped_column(String(255))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    site: Mapped[Site] = relationship()


class Server(Base):
    """One exotutor server of an installation whose servers share this database: its name
    (what ``devices.owner_host`` names), the base URL its peers reach it at, and when it last
    said it was alive (:mod:`sessions.servers`). A server registers itself at start and keeps
    its heartbeat; nothing is deleted when it stops, so a peer can say it was not reached."""

    __tablename__ = "servers"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(255), unique=True)
    url: Mapped[str] = mapped_column(String(1024))
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    heartbeat_at: Mapped[datetime] = mapped_column(default=utcnow)


class TherapySession(Base):
    """One session of a patient in the exoskeleton (or the simulator), with what it ran with.

    ``recorded_frames``/``dropped_frames`` count the telemetry the recorder stored and the
    frames it had to drop because the writer fell behind. ``owner_host``/``owner_pid`` and
    ``heartbeat_at`` say which process runs the session, so a later start can tell a dead
    owner from a live one.
    """

    __tablename__ = "sessions"
    __table_args__ = (
        CheckConstraint(_in("state", STATES), name="state"),
        CheckConstraint(_in("plant", PLANTS), name="plant"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    therapist_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    plant: Mapped[str] = mapped_column(String(8))
    exoskeleton_configuration: Mapped[str] = mapped_column(String(32))
    preset: Mapped[str | None] = mapped_column(String(32))
    scenario: Mapped[dict[str, Any] | None]
    controller_kind: Mapped[str] = mapped_column(String(32))
    controller_params: Mapped[dict[str, Any]] = mapped_column(default=dict)
    state: Mapped[str] = mapped_column(String(16), default=SessionState.CREATED.value)
    end_reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    software_version: Mapped[str] = mapped_column(String(32))
    telemetry_columns: Mapped[list[str] | None] = mapped_column(JSON)
    recorded_frames: Mapped[int] = mapped_column(default=0, server_default="0")
    dropped_frames: Mapped[int] = mapped_column(default=0, server_default="0")
    figures: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    """The bedside figures the server counted (:mod:`sessions.live_figures`), as of the last
    committed frame; None for a session recorded without them (a simulated one, or older)."""
    owner_host: Mapped[str | None] = mapped_column(String(255))
    owner_pid: Mapped[int | None]
    heartbeat_at: Mapped[datetime | None]
    notes: Mapped[str] = mapped_column(Text, default="", server_default="")
    """The therapist's notes on the session (what the report and the summary show)."""
    signed_off_by: Mapped[str | None] = mapped_column(String(64))
    """Who signed the session's record off (a user name, kept if the account goes); the notes
    are then final."""
    signed_off_at: Mapped[datetime | None]
    device_id: Mapped[int | None] = mapped_column(
        ForeignKey("devices.id", ondelete="RESTRICT"), index=True
    )
    """The device the session runs on (None: a session from before devices, or a simulation
    run from the command line)."""

    patient: Mapped[Patient] = relationship(back_populates="sessions")
    device: Mapped[Device | None] = relationship()
    therapist: Mapped[User | None] = relationship()
    parameter_changes: Mapped[list[ParameterChange]] = relationship(
        passive_deletes=True, order_by="ParameterChange.id"
    )
    safety_events: Mapped[list[SafetyEvent]] = relationship(
        passive_deletes=True, order_by="SafetyEvent.id"
    )


class ParameterChange(Base):
    """One change of a session parameter: who, when, old → new and why (the audit trail)."""

    __tablename__ = "parameter_changes"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    changed_at: Mapped[datetime] = mapped_column(default=utcnow)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    parameter: Mapped[str] = mapped_column(String(64))
    old_value: Mapped[Any] = mapped_column(JSON, nullable=True)
    new_value: Mapped[Any] = mapped_column(JSON, nullable=True)
    reason: Mapped[str] = mapped_column(Text, default="")
    t_s: Mapped[float | None] = mapped_column(Float)

    user: Mapped[User | None] = relationship()


class StepMetric(Base):
    """The metrics of one swing sub-phase of one step at one joint.

    RMS values are over the ``samples`` ticks of that sub-phase, so the RMS of a whole swing
    phase (seed 002 eqs. 5.1-5.3) is recovered exactly as ``sqrt(Σ n·rms² / Σ n)``. Robot gains are
    means over the sub-phase. The patient's impedance is the estimator's (a live session) or
    the value the simulator drew (a simulated session); NULL where nothing estimated it.
    """

    __tablename__ = "step_metrics"
    __table_args__ = (
        UniqueConstraint(
            "session_id", "step", "subphase", "joint", name="uq_step_metrics_session_step"
        ),
        CheckConstraint("subphase IN (1, 2)", name="subphase"),
        CheckConstraint("joint IN ('hip', 'knee', 'ankle')", name="joint"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    step: Mapped[int]
    subphase: Mapped[int]
    joint: Mapped[str] = mapped_column(String(8))
    samples: Mapped[int]
    t_start_s: Mapped[float] = mapped_column(Float)
    e_rms_deg: Mapped[float] = mapped_column(Float)
    tau_user_rms_nm: Mapped[float | None] = mapped_column(Float)
    tau_robot_rms_nm: Mapped[float] = mapped_column(Float)
    robot_stiffness_nm_per_rad: Mapped[float] = mapped_column(Float)
    robot_damping_nms_per_rad: Mapped[float | None] = mapped_column(Float)
    patient_stiffness_nm_per_rad: Mapped[float | None] = mapped_column(Float)
    patient_damping_nms_per_rad: Mapped[float | None] = mapped_column(Float)


class SafetyEvent(Base):
    """A limit the safety layer enforced (or a fault it latched) during a session."""

    __tablename__ = "safety_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    t_s: Mapped[float] = mapped_column(Float)
    occurred_at: Mapped[datetime] = mapped_column(default=utcnow)
    kind: Mapped[str] = mapped_column(String(32))
    joint: Mapped[str | None] = mapped_column(String(8))
    value: Mapped[float | None] = mapped_column(Float)
    limit: Mapped[float | None] = mapped_column(Float)
    message: Mapped[str] = mapped_column(Text, default="")


class TelemetryChunk(Base):
    """Consecutive telemetry frames of a session, packed as one float32 array.

    ``data`` holds ``frames × columns`` little-endian float32 values (``encoding`` ``f4le``),
    row-major, in the order of the session's ``telemetry_columns``
    (:data:`controller.runtime.telemetry.PACKED_COLUMNS` when it was recorded). One chunk is what the
    recorder committed at once: at most about a second at 200 Hz.
    """

    __tablename__ = "telemetry_chunks"
    __table_args__ = (
        UniqueConstraint("session_id", "seq", name="uq_telemetry_chunks_session_seq"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    seq: Mapped[int]
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    frames: Mapped[int]
    columns: Mapped[int]
    encoding: Mapped[str] = mapped_column(String(8), default="f4le")
    data: Mapped[bytes] = mapped_column(LargeBinary)


class SessionReport(Base):
    """A built report of a session, kept so that it is drawn once (seconds) and then served.

    ``fingerprint`` names what the report was drawn from (the session's record, its notes and
    sign-off, the earlier sessions it is compared with, the software); a report whose
    fingerprint no longer matches is drawn again.
    """

    __tablename__ = "session_reports"
    __table_args__ = (
        UniqueConstraint("session_id", "kind", name="uq_session_reports_session_kind"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))
    fingerprint: Mapped[str] = mapped_column(String(64))
    built_at: Mapped[datetime] = mapped_column(default=utcnow)
    build_s: Mapped[float] = mapped_column(Float)
    pages: Mapped[int]
    data: Mapped[bytes] = mapped_column(LargeBinary)


class AuditRecord(Base):
    """Something done to the data that must stay on record (a patient deleted, ...).

    No foreign keys: the record outlives the rows it describes.
    """

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(32))
    subject: Mapped[str] = mapped_column(String(64))
    details: Mapped[dict[str, Any]] = mapped_column(default=dict)


PLAN_STATUSES = ("proposed", "accepted", "changed")


class SessionPlan(Base):
    """A plan for a patient's next session (:mod:`sessions.planner`): what was proposed, and
    whether the therapist accepted it or changed it (``settings``: what they took).

    ``proposal`` is the whole plan as the API gave it (values, reasons, trends, the step rule),
    so the record says why each value was proposed even after the planner changes.
    """

    __tablename__ = "session_plans"
    __table_args__ = (CheckConstraint(_in("status", PLAN_STATUSES), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    based_on_session_id: Mapped[int | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL")
    )
    proposed_at: Mapped[datetime] = mapped_column(default=utcnow)
    proposed_to: Mapped[str] = mapped_column(String(64))
    proposal: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="proposed")
    decided_at: Mapped[datetime | None]
    decided_by: Mapped[str | None] = mapped_column(String(64))
    settings: Mapped[dict[str, Any] | None] = mapped_column(JSON)
