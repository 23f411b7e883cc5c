"""The clinic's side of a session under ``/api/sessions/{id}``: the end-of-session summary,
notes and sign-off, discarding a session that never started, comparing two sessions, the
clinical and technical PDF reports (built once, :mod:`sessions.report_cache`) and the FHIR
export (:mod:`sessions.fhir`).

Its own router (included by :func:`backend.app.create_app`), so the session lifecycle in
:mod:`backend.api` stays as it is. Handlers are plain ``def``: a report takes seconds.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import delete

from backend.api import DB, ReadDB, SessionId
from backend.manager import ConflictError
from backend.security import Therapist
from sessions.models import AuditRecord, TherapySession, utcnow
from sessions.outcomes import clinical_summary
from sessions.report_cache import report_pdf
from sessions.repository import get_session
from sessions.state import TERMINAL_STATES, SessionState

router = APIRouter(prefix="/api")

MAX_SESSION_NOTES_CHARS = 4000
_ENDED = {s.value for s in TERMINAL_STATES}


class NotesIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    notes: Annotated[str, Field(max_length=MAX_SESSION_NOTES_CHARS)]


def _summary(db: Any, session_id: int) -> dict[str, Any]:
    return clinical_summary(db, session_id)


@router.get("/sessions/{session_id}/summary", tags=["sessions"])
def read_summary(session_id: SessionId, _: Therapist, db: ReadDB) -> dict[str, Any]:
    """The end-of-session summary: duration, steps, cadence, distance, assistance, the
    patient's effort and tracking error per joint against the patient's earlier sessions,
    settings in words, safety events grouped, notes and sign-off."""
    return _summary(db, session_id)


@router.get("/sessions/{session_id}/compare/{other_id}", tags=["sessions"])
def compare(
    session_id: SessionId,
    other_id: Annotated[int, Path(ge=1, le=2**31 - 1, description="The other session's id")],
    _: Therapist,
    db: ReadDB,
) -> dict[str, Any]:
    """Two sessions' summaries side by side (``sessions``: this one, then the other)."""
    return {"sessions": [_summary(db, session_id), _summary(db, other_id)]}


@router.patch("/sessions/{session_id}/notes", tags=["sessions"])
def write_notes(
    session_id: SessionId, body: NotesIn, principal: Therapist, db: DB
) -> dict[str, Any]:
    """The therapist's notes on the session; refused once the session is signed off."""
    session = get_session(db, session_id, lock=True)
    if session.signed_off_at is not None:
        raise ConflictError(
            f"session {session_id} was signed off by {session.signed_off_by}: its notes are final"
        )
    session.notes = body.notes
    db.flush()
    return {"session_id": session_id, "notes": session.notes, "edited_by": principal.username}


@router.post("/sessions/{session_id}/signoff", tags=["sessions"])
def sign_off(session_id: SessionId, principal: Therapist, db: DB) -> dict[str, Any]:
    """Sign the session's record off (an ended session, once): the notes become final."""
    session = get_session(db, session_id, lock=True)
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
    return _summary(db, session_id)


@router.delete("/sessions/{session_id}", status_code=204, tags=["sessions"])
def discard(session_id: SessionId, principal: Therapist, db: DB) -> Response:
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


def pdf_response(database: Any, session_id: int, kind: str, filename: str) -> Response:
    """A report PDF from the cache (or built now), with how it was obtained in headers."""
    built = report_pdf(database, session_id, kind)
    return Response(
        built.data,
        media_type="application/pdf",
        headers={
            "Content-Disposition": f'attachment; filename="{filename}"',
            "X-Report-Pages": str(built.pages),
            "X-Report-Cached": "true" if built.cached else "false",
            "X-Report-Build-Seconds": f"{built.build_s:.2f}",
        },
    )


@router.get("/sessions/{session_id}/report-technical.pdf", tags=["reports"])
def report_technical_pdf(session_id: SessionId, _: Therapist, request: Request) -> Response:
    """The technical appendix: every page of the raw data, every change and event (grouped)."""
    return pdf_response(
        request.app.state.database,
        session_id,
        "technical",
        f"session-{session_id}-technical.pdf",
    )


@router.get("/sessions/{session_id}/fhir", tags=["reports"])
def fhir_bundle(session_id: SessionId, _: Therapist, db: ReadDB) -> JSONResponse:
    """The session as a FHIR R4 Bundle: a pseudonymous Patient, the Procedure, and an
    Observation per figure (UCUM units; LOINC codes where LOINC has one)."""
    from sessions.fhir import bundle

    return JSONResponse(
        bundle(db, session_id),
        media_type="application/fhir+json",
        headers={"Content-Disposition": f'attachment; filename="session-{session_id}.fhir.json"'},
    )


@router.get("/reference/normal", tags=["reports"])
def normal_reference(_: Therapist) -> dict[str, Any]:
    """A healthy person's stride-to-stride variability, as the band drawn under a patient's
    tracking error: per joint, the RMS over the swing phase of the packaged reference
    subject's standard deviation (Falisse et al. 2019; docs/science.md). A tracking error in
    the band is as close to the pattern as a healthy walker keeps to their own mean."""
    import numpy as np

    from controller.model.conventions import JOINTS
    from controller.model.gait import load_normative_cycle, toe_off_phase

    cycle = load_normative_cycle()
    swing = cycle.phase >= toe_off_phase(cycle)
    sd = cycle.angles_sd_deg[swing]
    return {
        "source": f"{cycle.dataset}: mean ± 1 SD of a healthy adult at {cycle.speed_m_s:g} m/s",
        "toe_off_pct": 100.0 * float(toe_off_phase(cycle)),
        "joints": {
            j: {"e_rms_deg": float(np.sqrt(np.mean(sd[:, i] ** 2)))} for i, j in enumerate(JOINTS)
        },
    }
