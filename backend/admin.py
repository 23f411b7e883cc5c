"""The admin's views of the server: the audit log (filtered) and the sessions running now.

User accounts are :mod:`backend.auth`'s (list, disable, enable, password, role) and
``POST /api/users``; this router adds what the admin screens read besides.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from sqlalchemy import select

from backend.api import Manager, ReadDB
from backend.security import Admin
from sessions.models import AuditRecord, TherapySession

router = APIRouter(prefix="/api/admin")

MAX_AUDIT_ROWS = 500


@router.get("/audit", tags=["users"])
def audit(
    _: Admin,
    db: ReadDB,
    user: Annotated[str | None, Query(max_length=64, description="Who acted")] = None,
    session: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="A session id")] = None,
    action: Annotated[str | None, Query(max_length=32, description="e.g. estop, start")] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_AUDIT_ROWS)] = 200,
) -> list[dict[str, Any]]:
    """The audit log, newest first; filters combine (all must match)."""
    stmt = select(AuditRecord).order_by(AuditRecord.id.desc()).limit(limit)
    if user:
        stmt = stmt.where(AuditRecord.actor == user)
    if session is not None:
        stmt = stmt.where(AuditRecord.subject == f"session {session}")
    if action:
        stmt = stmt.where(AuditRecord.action == action)
    return [
        {
            "id": r.id,
            "at": r.at.isoformat(),
            "actor": r.actor,
            "action": r.action,
            "subject": r.subject,
            "details": r.details,
        }
        for r in db.scalars(stmt)
    ]


@router.get("/sessions/running", tags=["users"])
def running_sessions(_: Admin, db: ReadDB, manager: Manager) -> list[dict[str, Any]]:
    """Sessions with a loop now: patient code, state, live status, therapist."""
    out = []
    for session_id in manager.running_ids():
        session = db.get(TherapySession, session_id)
        if session is None:
            continue
        described = manager.describe(session).model_dump(mode="json")
        described["patient_code"] = session.patient.code
        described["therapist"] = session.therapist.username if session.therapist else None
        out.append(described)
    return out
