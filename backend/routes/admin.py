"""The admin's views of the server: the audit log (filtered), the user names under login
attack now, the sessions running now, and the servers sharing the database.

A site's admin reads the audit log of her sites only (:func:`site_subjects`): rows about
their sessions, patients, members and the site itself; the rest is the global admin's.

User accounts are :mod:`backend.routes.users`'; these are what the admin screens read besides.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from sqlalchemy import ColumnElement, String, cast, literal, or_, select

from backend.deps import Admin, Manager, ReadDB, UserManager
from backend.scope import Scope
from sessions.devices import list_devices
from sessions.models import (
    AuditRecord,
    Patient,
    Site,
    SiteMember,
    TherapySession,
    User,
    utcnow,
)
from sessions.servers import list_servers

router = APIRouter(prefix="/api/admin", tags=["admin"])

MAX_AUDIT_ROWS = 500


@router.get("/audit")
def audit(
    scope: UserManager,
    db: ReadDB,
    user: Annotated[str | None, Query(max_length=64, description="Who acted")] = None,
    session: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="A session id")] = None,
    action: Annotated[
        str | None,
        Query(
            max_length=32,
            description="e.g. estop, start, read (a patient's data), user_add, user_role, "
            "user_disable, user_enable, user_password, login_attack",
        ),
    ] = None,
    subject: Annotated[
        str | None,
        Query(max_length=64, description="What was acted on, e.g. 'user anna', 'session 3'"),
    ] = None,
    since: Annotated[datetime | None, Query(description="Only rows at or after (ISO 8601)")] = None,
    until: Annotated[datetime | None, Query(description="Only rows before (ISO 8601)")] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_AUDIT_ROWS)] = 200,
) -> list[dict[str, Any]]:
    """The audit log, newest first; filters combine (all must match). A site's admin sees
    her sites' rows only."""
    stmt = select(AuditRecord).order_by(AuditRecord.id.desc()).limit(limit)
    if scope.admin_sites is not None:
        stmt = stmt.where(site_subjects(scope))
    if user:
        stmt = stmt.where(AuditRecord.actor == user)
    if session is not None:
        stmt = stmt.where(AuditRecord.subject == f"session {session}")
    if action:
        stmt = stmt.where(AuditRecord.action == action)
    if subject:
        stmt = stmt.where(AuditRecord.subject == subject)
    if since is not None:
        stmt = stmt.where(AuditRecord.at >= _utc(since))
    if until is not None:
        stmt = stmt.where(AuditRecord.at < _utc(until))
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


def site_subjects(scope: Scope) -> ColumnElement[bool]:
    """Audit rows about a site admin's sites: their sessions, patients, members, the sites."""
    sites = sorted(scope.admin_sites or ())
    patients = select(Patient.id).where(Patient.site_id.in_(sites))
    return or_(
        AuditRecord.subject.in_(
            select(literal("session ") + cast(TherapySession.id, String)).where(
                TherapySession.patient_id.in_(patients)
            )
        ),
        AuditRecord.subject.in_(
            select(literal("patient ") + cast(Patient.id, String)).where(Patient.site_id.in_(sites))
        ),
        AuditRecord.subject.in_(
            select(literal("user ") + User.username)
            .join(SiteMember, SiteMember.user_id == User.id)
            .where(SiteMember.site_id.in_(sites))
        ),
        AuditRecord.subject.in_(select(literal("site ") + Site.name).where(Site.id.in_(sites))),
    )


def _utc(moment: datetime) -> datetime:
    """A filter's time in UTC (one given without a zone is read as UTC)."""
    if moment.tzinfo is None:
        return moment.replace(tzinfo=UTC)
    return moment.astimezone(UTC)


@router.get("/logins")
def logins_under_attack(_: Admin, request: Request) -> dict[str, Any]:
    """User names that keep failing to log in (10 or more wrong passwords in the last 15
    minutes, from any address): reported here and in the audit log, never locked (each
    failing address is held back on its own)."""
    now = time.monotonic()
    return {
        "under_attack": [
            {
                "username": a.username,
                "failures": a.failures,
                "addresses": a.addresses,
                "first_s_ago": round(now - a.since, 1),
                "last_s_ago": round(now - a.last, 1),
                "locked": False,
            }
            for a in request.app.state.login_guard.under_attack()
        ]
    }


@router.get("/sessions/running")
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


@router.get("/servers")
def servers(_: Admin, db: ReadDB, manager: Manager) -> list[dict[str, Any]]:
    """The servers sharing this database (docs/server.md, "Several servers, one database"):
    name, URL, when each started and how long ago it last beat (``this``: the one answering),
    and the devices wired to each."""
    now = utcnow()
    owners: dict[str | None, list[str]] = {}
    for device in list_devices(db):
        owners.setdefault(device.owner_host, []).append(device.name)
    return [
        {
            "name": s.name,
            "url": s.url,
            "this": s.name == manager.fleet.name,
            "started_at": s.started_at,
            "heartbeat_age_s": round((now - s.heartbeat_at).total_seconds(), 1),
            "devices": owners.get(s.name, []),
        }
        for s in list_servers(db)
    ]
