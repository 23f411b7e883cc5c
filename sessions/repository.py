"""What the application does to the store: users, patients, sessions, their records.

Every function takes an ORM session (``db``) and leaves committing to the caller, so one
request or one command is one transaction (:meth:`sessions.db.Database.transaction`). Values
are checked here, with messages that name the field and the allowed range, before the
database's own constraints would refuse them less clearly.
"""

from __future__ import annotations

import inspect
import math
import os
import re
import socket
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime, timedelta
from importlib import metadata
from typing import Any, cast

from sqlalchemy import CursorResult, delete, func, insert, select, update
from sqlalchemy.orm import Session

from controller.control.base import make_controller
from controller.model.exoskeleton import CONFIGURATIONS
from sessions.errors import (
    ConfirmationError,
    NotFoundError,
    SessionClosedError,
    StoreConfigError,
)
from sessions.models import (
    PLANTS,
    ROLES,
    SIDES,
    AuditRecord,
    ParameterChange,
    Patient,
    SafetyEvent,
    StepMetric,
    TelemetryChunk,
    TherapySession,
    User,
    utcnow,
)
from sessions.passwords import MIN_PASSWORD_LENGTH, hash_password
from sessions.sites import default_site, set_memberships
from sessions.state import ACTIVE_STATES, TERMINAL_STATES, SessionState, check_transition

CODE_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")
USERNAME_PATTERN = re.compile(r"^[A-Za-z0-9_.@-]{1,64}$")
CUSTOM_CONFIGURATION = "custom"
"""The configuration name of a per-joint mix that is none of the named ones."""
STALE_AFTER_S = 60.0
"""A session whose owner runs on another host is presumed dead after this long without a
heartbeat (the recorder beats every flush, about twice a second)."""


def software_version() -> str:
    """The installed exotutor version (``unknown`` when run from an uninstalled tree)."""
    try:
        return metadata.version("exotutor")
    except metadata.PackageNotFoundError:
        return "unknown"


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise StoreConfigError(message)


# -- users ----------------------------------------------------------------------------------


def update_account(
    db: Session,
    user: User,
    *,
    disabled: bool | None = None,
    password: str | None = None,
    role: str | None = None,
) -> User:
    """Change an account and revoke every token it holds (its ``token_version`` goes up):
    a disable, a new password or a new role ends the user's sessions everywhere.

    Raises:
        StoreConfigError: a short password or an unknown role.
    """
    if password is not None:
        _require(
            len(password) >= MIN_PASSWORD_LENGTH,
            f"user.password: at least {MIN_PASSWORD_LENGTH} characters",
        )
        user.password_hash = hash_password(password)
    if role is not None:
        _require(role in ROLES, f"user.role = {role!r}: allowed values are {', '.join(ROLES)}")
        user.role = role
    if disabled is not None:
        user.disabled = disabled
    user.token_version += 1
    db.flush()
    return user


def create_user(
    db: Session,
    username: str,
    role: str,
    password: str,
    sites: Mapping[str, str] | None = None,
) -> User:
    """Add a user with a salted password hash, a member of ``sites`` (name → membership
    role, :data:`sessions.models.SITE_ROLES`; default: the store's only site).

    Raises:
        StoreConfigError: a malformed username, an unknown role, a short password, a
            username already taken, or no sites given while the store has several.
        NotFoundError: an unknown site.
    """
    _require(
        bool(USERNAME_PATTERN.match(username)),
        f"user.username = {username!r}: 1-64 letters, digits or _ . @ -",
    )
    _require(role in ROLES, f"user.role = {role!r}: allowed values are {', '.join(ROLES)}")
    _require(
        len(password) >= MIN_PASSWORD_LENGTH,
        f"user.password: at least {MIN_PASSWORD_LENGTH} characters",
    )
    if db.scalar(select(User.id).where(User.username == username)) is not None:
        raise StoreConfigError(f"user.username = {username!r}: already taken")
    if sites is None:
        sites = {default_site(db, field="user.sites").name: "member"}
    user = User(username=username, role=role, password_hash=hash_password(password))
    db.add(user)
    db.flush()
    set_memberships(db, user, sites)
    return user


def get_user(db: Session, username: str) -> User:
    """The user called ``username``.

    Raises:
        NotFoundError: no such user.
    """
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        raise NotFoundError(f"user {username!r} does not exist")
    return user


# -- patients -------------------------------------------------------------------------------


def create_patient(
    db: Session,
    code: str,
    *,
    birth_year: int | None = None,
    affected_side: str = "none",
    impairment_notes: str = "",
    height_m: float | None = None,
    mass_kg: float | None = None,
    site_id: int | None = None,
) -> Patient:
    """Add a patient under a pseudonymous ``code`` (never a name), in site ``site_id``
    (default: the store's only site, :func:`sessions.sites.default_site`).

    Raises:
        StoreConfigError: a value out of range or a code already in use.
    """
    _require(
        bool(CODE_PATTERN.match(code)),
        f"patient.code = {code!r}: 1-32 letters, digits or _ . - (a pseudonym, not a name)",
    )
    this_year = datetime.now(UTC).year
    _require(
        birth_year is None or 1900 <= birth_year <= this_year,
        f"patient.birth_year = {birth_year}: allowed range is 1900-{this_year}",
    )
    _require(
        affected_side in SIDES,
        f"patient.affected_side = {affected_side!r}: allowed values are {', '.join(SIDES)}",
    )
    _require(
        height_m is None or 0.5 <= height_m <= 2.5,
        f"patient.height_m = {height_m}: allowed range is 0.5-2.5 m",
    )
    _require(
        mass_kg is None or 10.0 <= mass_kg <= 300.0,
        f"patient.mass_kg = {mass_kg}: allowed range is 10-300 kg",
    )
    if db.scalar(select(Patient.id).where(Patient.code == code)) is not None:
        raise StoreConfigError(f"patient.code = {code!r}: already in use")
    if site_id is None:
        site_id = default_site(db, field="patient.site").id
    patient = Patient(
        code=code,
        site_id=site_id,
        birth_year=birth_year,
        affected_side=affected_side,
        impairment_notes=impairment_notes,
        height_m=height_m,
        mass_kg=mass_kg,
    )
    db.add(patient)
    db.flush()
    return patient


def get_patient(db: Session, code: str) -> Patient:
    """The patient with pseudonymous ``code``.

    Raises:
        NotFoundError: no such patient.
    """
    patient = db.scalar(select(Patient).where(Patient.code == code))
    if patient is None:
        raise NotFoundError(f"patient {code!r} does not exist")
    return patient


def delete_patient(db: Session, code: str, *, confirm: str, actor: str) -> AuditRecord:
    """Delete a patient and every session of theirs, leaving an audit record.

    The caller must repeat the patient's code in ``confirm`` (what a person types to confirm).
    The audit record keeps who deleted which code, when, and how much was deleted; nothing of
    the patient's data.

    Raises:
        NotFoundError: no such patient.
        ConfirmationError: ``confirm`` is not the patient's code.
    """
    patient = get_patient(db, code)
    if confirm != code:
        raise ConfirmationError(
            f"deleting patient {code!r} deletes all their sessions: confirm by giving the "
            "patient's code exactly"
        )
    session_ids = list(
        db.scalars(select(TherapySession.id).where(TherapySession.patient_id == patient.id))
    )
    frames = db.scalar(
        select(func.coalesce(func.sum(TherapySession.recorded_frames), 0)).where(
            TherapySession.patient_id == patient.id
        )
    )
    db.execute(delete(Patient).where(Patient.id == patient.id))  # sessions cascade
    db.expunge(patient)
    record = AuditRecord(
        actor=actor,
        action="delete_patient",
        subject=f"patient {code}",
        details={
            "sessions": len(session_ids),
            "session_ids": session_ids,
            "frames": int(frames or 0),
        },
    )
    db.add(record)
    db.flush()
    return record


# -- sessions -------------------------------------------------------------------------------


def create_session(
    db: Session,
    patient: Patient,
    *,
    controller_kind: str,
    controller_params: Mapping[str, Any] | None = None,
    exoskeleton_configuration: str = "knee",
    plant: str = "sim",
    therapist: User | None = None,
    preset: str | None = None,
    scenario: Mapping[str, Any] | None = None,
) -> TherapySession:
    """Add a session in state ``created``.

    The controller is built once from ``controller_kind`` and ``controller_params`` so that a
    session can never be stored with parameters its controller would refuse.

    Raises:
        StoreConfigError: an unknown plant or exoskeleton configuration.
        controller.errors.ConfigError: a controller kind or parameter the core refuses.
    """
    _require(plant in PLANTS, f"session.plant = {plant!r}: allowed values are {', '.join(PLANTS)}")
    configurations = (*CONFIGURATIONS, CUSTOM_CONFIGURATION)
    _require(
        exoskeleton_configuration in configurations,
        f"session.exoskeleton_configuration = {exoskeleton_configuration!r}: allowed values "
        f"are {', '.join(configurations)}",
    )
    params = effective_parameters(controller_kind, controller_params or {})
    session = TherapySession(
        patient_id=patient.id,
        therapist_id=None if therapist is None else therapist.id,
        plant=plant,
        exoskeleton_configuration=exoskeleton_configuration,
        preset=preset,
        scenario=None if scenario is None else dict(scenario),
        controller_kind=controller_kind,
        controller_params=params,
        state=SessionState.CREATED.value,
        software_version=software_version(),
    )
    db.add(session)
    db.flush()
    return session


def _json_value(value: Any) -> Any:
    """A parameter value as JSON can hold it (arrays become lists)."""
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_json_value(v) for v in value]
    return str(value)


def effective_parameters(kind: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters a controller really runs with: the given ones over its defaults.

    Stored with the session so a researcher sees every value, not only those someone set.

    Raises:
        controller.errors.ConfigError: a kind or parameter the core refuses.
    """
    controller = make_controller(kind, dict(params))
    defaults = {
        name: p.default
        for name, p in inspect.signature(type(controller)).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    return {k: _json_value(v) for k, v in {**defaults, **params}.items()}


def get_session(db: Session, session_id: int, *, lock: bool = False) -> TherapySession:
    """The session ``session_id`` (``lock``: row-locked until commit, on PostgreSQL).

    Raises:
        NotFoundError: no such session.
    """
    stmt = select(TherapySession).where(TherapySession.id == session_id)
    if lock:
        stmt = stmt.with_for_update()
    session = db.scalar(stmt)
    if session is None:
        raise NotFoundError(f"session {session_id} does not exist")
    return session


def list_sessions(db: Session, patient: Patient | None = None) -> list[TherapySession]:
    """Sessions, oldest first (of one patient, or all)."""
    stmt = select(TherapySession).order_by(TherapySession.id)
    if patient is not None:
        stmt = stmt.where(TherapySession.patient_id == patient.id)
    return list(db.scalars(stmt))


def _claim(session: TherapySession, now: datetime) -> None:
    """This process runs the session now (see :func:`mark_interrupted`)."""
    session.owner_host = socket.gethostname()
    session.owner_pid = os.getpid()
    session.heartbeat_at = now


def transition(
    db: Session, session_id: int, new_state: SessionState | str, *, reason: str | None = None
) -> TherapySession:
    """Move a session to ``new_state`` if the state machine allows it.

    Going to ``running`` the first time sets ``started_at``; a final state sets ``ended_at``
    and ``end_reason``. Going to ``running`` or ``paused`` makes this process the owner.

    Raises:
        NotFoundError: no such session.
        IllegalTransitionError: a change the state machine refuses (nothing is changed).
    """
    session = get_session(db, session_id, lock=True)
    target = check_transition(session.state, new_state)
    now = utcnow()
    session.state = target.value
    if target is SessionState.RUNNING and session.started_at is None:
        session.started_at = now
    if target in ACTIVE_STATES:
        _claim(session, now)
    if target in TERMINAL_STATES:
        session.ended_at = now
        session.end_reason = reason
    db.flush()
    return session


def _require_open(session: TherapySession, what: str) -> None:
    if session.state in TERMINAL_STATES:
        raise SessionClosedError(
            f"session {session.id} is {session.state}: {what} can no longer be added"
        )


def change_parameter(
    db: Session,
    session_id: int,
    parameter: str,
    new_value: Any,
    *,
    user: User | None = None,
    reason: str = "",
    t_s: float | None = None,
) -> ParameterChange:
    """Change one controller parameter of a session and keep the change on record.

    The new parameters are checked by building the controller with them.

    Raises:
        NotFoundError: no such session.
        SessionClosedError: the session has ended.
        controller.errors.ConfigError: a parameter the controller does not take or a value
            it refuses (nothing is changed).
    """
    session = get_session(db, session_id, lock=True)
    _require_open(session, "parameter changes")
    params = dict(session.controller_params)
    old_value = params.get(parameter)
    params[parameter] = new_value
    make_controller(session.controller_kind, params)
    session.controller_params = params
    change = ParameterChange(
        session_id=session_id,
        user_id=None if user is None else user.id,
        parameter=parameter,
        old_value=old_value,
        new_value=new_value,
        reason=reason,
        t_s=t_s,
    )
    db.add(change)
    db.flush()
    return change


def add_safety_event(
    db: Session,
    session_id: int,
    kind: str,
    t_s: float,
    *,
    joint: str | None = None,
    value: float | None = None,
    limit: float | None = None,
    message: str = "",
) -> SafetyEvent:
    """Record a safety event (a limit enforced, a fault latched) of a session.

    Raises:
        NotFoundError: no such session.
        StoreConfigError: an empty kind or an unknown joint.
    """
    get_session(db, session_id)
    event = SafetyEvent(
        session_id=session_id, **_safety_values(kind, t_s, joint, value, limit, message)
    )
    db.add(event)
    db.flush()
    return event


def _safety_values(
    kind: str,
    t_s: float,
    joint: str | None,
    value: float | None,
    limit: float | None,
    message: str,
) -> dict[str, Any]:
    """Validated column values of a safety event (shared with the recorder)."""
    _require(0 < len(kind) <= 32, f"safety_event.kind = {kind!r}: 1-32 characters")
    _require(
        joint in (None, "hip", "knee", "ankle"),
        f"safety_event.joint = {joint!r}: allowed values are hip, knee, ankle or none",
    )
    _require(math.isfinite(t_s), f"safety_event.t_s = {t_s}: must be finite")
    return {
        "kind": kind,
        "t_s": float(t_s),
        "joint": joint,
        "value": None if value is None else float(value),
        "limit": None if limit is None else float(limit),
        "message": message,
        "occurred_at": utcnow(),
    }


def add_step_metrics(db: Session, session_id: int, rows: Iterable[Mapping[str, Any]]) -> int:
    """Store per-step metric rows (from :mod:`sessions.stepmetrics`); returns how many."""
    values = [{**row, "session_id": session_id} for row in rows]
    if values:
        db.execute(insert(StepMetric), values)
    return len(values)


def step_metrics(db: Session, session_id: int) -> list[StepMetric]:
    """A session's metric rows ordered by step, sub-phase and joint."""
    return list(
        db.scalars(
            select(StepMetric)
            .where(StepMetric.session_id == session_id)
            .order_by(StepMetric.step, StepMetric.subphase, StepMetric.id)
        )
    )


def add_audit_record(
    db: Session, actor: str, action: str, subject: str, details: Mapping[str, Any] | None = None
) -> AuditRecord:
    """Add one audit row inside the caller's transaction (committed with its change)."""
    row = AuditRecord(actor=actor, action=action, subject=subject[:64], details=dict(details or {}))
    db.add(row)
    return row


def audit_log(db: Session) -> list[AuditRecord]:
    """Every audit record, oldest first."""
    return list(db.scalars(select(AuditRecord).order_by(AuditRecord.id)))


# -- recovery after a crash -----------------------------------------------------------------


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def mark_interrupted(
    db: Session, *, now: datetime | None = None, stale_after_s: float = STALE_AFTER_S
) -> list[int]:
    """Mark sessions left ``running``/``paused`` by a dead process as ``interrupted``.

    An owner on this host is dead when its process id no longer exists; an owner elsewhere
    (a clinic's shared server) when its heartbeat is older than ``stale_after_s``. Their
    telemetry, metrics and events are kept. Returns the ids marked.
    """
    now = now or utcnow()
    host = socket.gethostname()
    stale_before = now - timedelta(seconds=stale_after_s)
    candidates = db.scalars(
        select(TherapySession).where(TherapySession.state.in_([s.value for s in ACTIVE_STATES]))
    ).all()
    marked: list[int] = []
    for session in candidates:
        if session.owner_host == host and session.owner_pid is not None:
            dead = not _pid_alive(session.owner_pid)
        else:
            last_seen = session.heartbeat_at or session.started_at or session.created_at
            dead = last_seen < stale_before
        if not dead:
            continue
        ended = session.heartbeat_at or now
        # An UPDATE returns a CursorResult (it has the row count); Session.execute's stub
        # only says Result.
        result = cast(
            "CursorResult[Any]",
            db.execute(
                update(TherapySession)
                .where(TherapySession.id == session.id, TherapySession.state == session.state)
                .values(
                    state=SessionState.INTERRUPTED.value,
                    ended_at=ended,
                    end_reason=(
                        f"the process that ran it ({session.owner_host or 'unknown host'}, pid "
                        f"{session.owner_pid}) ended without closing it; found at start-up"
                    ),
                ),
            ),
        )
        if result.rowcount:
            marked.append(session.id)
    db.expire_all()
    return marked


def mark_interrupted_span(
    db: Session,
    session_id: int,
    *,
    first_tick: int,
    last_tick: int,
    first_t_s: float,
    last_t_s: float,
    frames: int,
    imported: int,
    now: datetime | None = None,
) -> bool:
    """Mark an active session whose server died ``interrupted``, with the span its loop's
    spool held (:mod:`sessions.spool_import`). Returns False for a session that had ended.

    The end time is the spool's last frame (the session's start plus its last time), else the
    last heartbeat.
    """
    session = db.get(TherapySession, session_id)
    if session is None or session.state not in {s.value for s in ACTIVE_STATES}:
        return False
    ended = session.heartbeat_at or now or utcnow()
    if session.started_at is not None and frames > 0 and last_t_s == last_t_s:
        ended = session.started_at + timedelta(seconds=max(0.0, last_t_s))
    span = (
        f"ticks {first_tick}-{last_tick} ({first_t_s:.3f}-{last_t_s:.3f} s, {frames} frames)"
        if frames > 0
        else "no frames"
    )
    result = cast(
        "CursorResult[Any]",
        db.execute(
            update(TherapySession)
            .where(TherapySession.id == session_id, TherapySession.state == session.state)
            .values(
                state=SessionState.INTERRUPTED.value,
                ended_at=ended,
                end_reason=(
                    f"the process that ran it ({session.owner_host or 'unknown host'}, pid "
                    f"{session.owner_pid}) ended without closing it; found at start-up. "
                    f"The loop's spool held {span}; {imported} frames were imported from it"
                ),
            ),
        ),
    )
    db.expire_all()
    return bool(result.rowcount)


def telemetry_chunk_count(db: Session, session_id: int) -> int:
    """How many telemetry chunks a session has."""
    return int(
        db.scalar(
            select(func.count())
            .select_from(TelemetryChunk)
            .where(TelemetryChunk.session_id == session_id)
        )
        or 0
    )
