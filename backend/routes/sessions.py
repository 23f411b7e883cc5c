"""Therapy sessions as records: create one, list and read them, the end-of-session summary and
the comparison of two, notes and sign-off, discarding one that never started; and the
catalogues a session is created from (impairment presets, exoskeletons, controllers and the
allowed ranges).

Driving a running session (start, pause, weights, e-stop …) is :mod:`backend.routes.live`'s;
its files (reports, telemetry, FHIR) are :mod:`backend.routes.reports`'. Handlers are plain
``def`` (FastAPI runs them in its thread pool): creating a session builds its plan, and a
summary reads every step.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Response
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from backend.audit import Reads
from backend.deps import DB, CurrentUser, Manager, ReadDB, Scoped, Therapist, VisibleSession
from backend.errors import ConflictError
from backend.manager import SessionManager
from backend.schemas import (
    CLINICAL_ALPHA_RANGE,
    CLINICAL_BETA_RANGE,
    DURATION_RANGE_S,
    NotesIn,
    SessionIn,
    SessionOut,
)
from backend.scope import Scope, session_site, visible_patient, visible_session
from backend.vocabulary import browser_limits, browser_vocabulary
from controller.control.base import CONTROLLER_KINDS, controller_joints
from controller.model.exoskeleton import CONFIGURATIONS, RANGE_OF_MOTION_DEG
from controller.model.gait import SPEED_RANGE_KMH
from controller.system.patient import DEFAULT_PRESET, PRESETS
from sessions.models import AuditRecord, TherapySession, utcnow
from sessions.outcomes import clinical_summary
from sessions.repository import effective_parameters, get_session
from sessions.state import ACTIVE_STATES, TERMINAL_STATES, SessionState

router = APIRouter(prefix="/api", tags=["sessions"])

_ENDED = {s.value for s in TERMINAL_STATES}


def session_out(manager: SessionManager, session_id: int) -> SessionOut:
    """A session as it is now, live status included (404 for an unknown id)."""
    with manager.database.transaction() as db:
        return manager.describe(get_session(db, session_id))


@router.post("/sessions", response_model=SessionOut, status_code=201)
def add_session(
    body: SessionIn, principal: Therapist, scope: Scoped, db: DB, manager: Manager
) -> SessionOut:
    visible_patient(db, scope, body.patient_id)  # 404 for a patient of another site
    return manager.describe(manager.create(db, body, principal))


@router.get("/sessions", response_model=list[SessionOut])
def list_sessions(
    _: Therapist,
    scope: Scoped,
    db: ReadDB,
    manager: Manager,
    patient_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    state: Annotated[
        str | None,
        Query(
            pattern=r"^(live|created|starting|running|paused|completed|aborted|interrupted)$",
            description="one state, or `live` for starting, running and paused (the "
            "dashboard reconnects to these after a reload)",
        ),
    ] = None,
) -> list[SessionOut]:
    stmt = select(TherapySession).where(scope.sessions_where()).order_by(TherapySession.id)
    if patient_id is not None:
        stmt = stmt.where(TherapySession.patient_id == patient_id)
    if state is not None:
        states = [s.value for s in ACTIVE_STATES] if state == "live" else [state]
        stmt = stmt.where(TherapySession.state.in_(states))
    return [manager.describe(s) for s in db.scalars(stmt)]


@router.get("/sessions/{session_id}", response_model=SessionOut)
def read_session(
    session_id: VisibleSession, principal: Therapist, manager: Manager, reads: Reads
) -> SessionOut:
    out = session_out(manager, session_id)
    reads.read(principal.username, "session", session_id)  # one row per look, not per poll
    return out


@router.get("/sessions/{session_id}/summary")
def read_summary(
    session_id: VisibleSession, principal: Therapist, scope: Scoped, db: ReadDB, reads: Reads
) -> dict[str, Any]:
    """The end-of-session summary: duration, steps, cadence, distance, assistance, the
    patient's effort and tracking error per joint against the patient's earlier sessions,
    settings in words, safety events grouped, notes and sign-off."""
    out = _free_text(clinical_summary(db, session_id), scope, db, session_id)
    reads.read(principal.username, "summary", session_id)
    return out


@router.get("/sessions/{session_id}/compare/{other_id}")
def compare(
    session_id: VisibleSession,
    other_id: Annotated[int, Path(ge=1, le=2**31 - 1, description="The other session's id")],
    principal: Therapist,
    scope: Scoped,
    db: ReadDB,
    reads: Reads,
) -> dict[str, Any]:
    """Two sessions' summaries side by side (``sessions``: this one, then the other)."""
    visible_session(db, scope, other_id)  # the other one is bounded by the caller's sites too
    out = {
        "sessions": [
            _free_text(clinical_summary(db, sid), scope, db, sid) for sid in (session_id, other_id)
        ]
    }
    for sid in (session_id, other_id):
        reads.read(principal.username, "summary", sid)
    return out


@router.patch("/sessions/{session_id}/notes")
def write_notes(
    session_id: VisibleSession, body: NotesIn, principal: Therapist, scope: Scoped, db: DB
) -> dict[str, Any]:
    """The therapist's notes on the session; refused once the session is signed off."""
    session = get_session(db, session_id, lock=True)
    scope.require_notes(session.patient.site_id)
    if session.signed_off_at is not None:
        raise ConflictError(
            f"session {session_id} was signed off by {session.signed_off_by}: its notes are final"
        )
    session.notes = body.notes
    db.flush()
    return {"session_id": session_id, "notes": session.notes, "edited_by": principal.username}


@router.post("/sessions/{session_id}/signoff")
def sign_off(
    session_id: VisibleSession, principal: Therapist, scope: Scoped, db: DB
) -> dict[str, Any]:
    """Sign the session's record off (an ended session, once): the notes become final."""
    session = get_session(db, session_id, lock=True)
    scope.require_notes(session.patient.site_id)
    if session.state not in _ENDED:
        raise ConflictError(
            f"session {session_id} is {session.state}: only an ended session can be signed off"
        )
    if session.signed_off_at is not None:
        raise ConflictError(
            f"session {session_id} was already signed off by {session.signed_off_by}"
        )
    session.signed_off_by = principal.username
    session.signed_off_at = utcnow()
    db.add(
        AuditRecord(
            actor=principal.username,
            action="sign_off",
            subject=f"session {session_id}",
            details={"notes_chars": len(session.notes or "")},
        )
    )
    db.flush()
    return clinical_summary(db, session_id)


@router.delete("/sessions/{session_id}", status_code=204)
def discard(session_id: VisibleSession, principal: Therapist, db: DB) -> Response:
    """Discard a session that never started (created, nothing recorded); an audit record
    keeps who discarded which."""
    session = get_session(db, session_id, lock=True)
    if session.state != SessionState.CREATED.value or session.started_at is not None:
        raise ConflictError(
            f"session {session_id} is {session.state}: only a session that never started "
            "can be discarded"
        )
    patient = session.patient.code
    db.execute(delete(TherapySession).where(TherapySession.id == session_id))
    db.expunge(session)
    db.add(
        AuditRecord(
            actor=principal.username,
            action="discard_session",
            subject=f"session {session_id}",
            details={"patient": patient},
        )
    )
    db.flush()
    return Response(status_code=204)


def _free_text(
    summary: dict[str, Any], scope: Scope, db: Session, session_id: int
) -> dict[str, Any]:
    """The summary, its notes blanked for a caller who may not read the site's free text."""
    site = session_site(db, session_id)
    if site is not None and not scope.sees_notes(site) and "notes" in summary:
        summary = {**summary, "notes": ""}
    return summary


# -- the catalogues a session is created from ----------------------------------------------


@router.get("/presets")
def presets(_: CurrentUser, manager: Manager = None) -> dict[str, Any]:  # type: ignore[assignment]
    """Impairment presets, exoskeleton configurations, controllers, and the allowed ranges
    (``bounds.rom_deg``: the widest range of motion a patient's may be, per joint, from this
    installation's limits; the server always injects the manager, a direct call may not)."""
    rom_bounds = manager.limits.rom_bounds_deg() if manager is not None else {}
    return {
        "presets": {
            name: {
                joint: {
                    "stiffness_nm_per_rad": [list(r) for r in imp.stiffness_nm_per_rad],
                    "damping_nms_per_rad": [list(r) for r in imp.damping_nms_per_rad],
                }
                for joint, imp in joints.items()
            }
            for name, joints in PRESETS.items()
        },
        "exoskeletons": {
            name: {
                joint: mode.value
                for joint, mode in zip(("hip", "knee", "ankle"), modes, strict=True)
            }
            for name, modes in CONFIGURATIONS.items()
        },
        "range_of_motion_deg": {
            task: {j: list(r) for j, r in joints.items()}
            for task, joints in RANGE_OF_MOTION_DEG.items()
        },
        "controllers": list(CONTROLLER_KINDS),
        "controller_defaults": {kind: effective_parameters(kind, {}) for kind in CONTROLLER_KINDS},
        "bounds": {
            "alpha": {"therapist": list(CLINICAL_ALPHA_RANGE), "researcher": [0.0, 1e9]},
            "beta": {"therapist": list(CLINICAL_BETA_RANGE), "researcher": [0.0, 1e9]},
            "speed_kmh": list(SPEED_RANGE_KMH),
            "duration_s": list(DURATION_RANGE_S),
            "rom_deg": {joint: list(bounds) for joint, bounds in rom_bounds.items()},
        },
        "defaults": {
            "alpha": effective_parameters("mpc", {})["alpha"],
            "beta": effective_parameters("mpc", {})["beta"],
            "speed_kmh": 1.9,
            "duration_s": 300.0,
            "preset": DEFAULT_PRESET,
            "exoskeleton": "knee",
            "controller": "mpc",
        },
        # the words and numbers the dashboard quotes, from the modules that define them
        "vocabulary": browser_vocabulary(),
        "limits": browser_limits(),
    }


@router.get("/controllers")
def controllers(_: CurrentUser) -> dict[str, Any]:
    """Per controller kind: its default parameters (what the form resets to when the kind
    changes: optimal's α is 1000, the MPC's 15000), whether it has α/β weights, and the joints
    it can drive (an exoskeleton actuating none of them is refused with a 422)."""
    from backend.plans import takes_weights

    return {
        kind: {
            "defaults": effective_parameters(kind, {}),
            "weights": takes_weights(kind),
            "acts_on": list(controller_joints(kind)),
        }
        for kind in CONTROLLER_KINDS
    }
