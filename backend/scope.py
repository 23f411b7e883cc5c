"""Who may see which patient: the one place that bounds every request by the caller's sites.

The promise: a user who is not a member of a patient's site gets **404** for that patient,
each of their sessions, reports, notes, telemetry sockets and live controls, exactly as for an
id that does not exist (existence is not revealed); lists leave them out. The global
``admin`` role sees every site. Within a site the account's role still decides what may be
done (:mod:`backend.security`); the membership adds the therapist's view of free text for a
researcher (``therapist``) or the management of the site's users and audit (``admin``), see
:mod:`sessions.sites`.

Routes never check sites themselves: they name :data:`backend.deps.VisibleSession`,
:data:`backend.deps.VisiblePatient` or :data:`backend.deps.Scoped`, which call this module.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import ColumnElement, select, true
from sqlalchemy.orm import Session

from backend.plans import ForbiddenError
from backend.security import Principal
from sessions.errors import NotFoundError
from sessions.models import Device, Patient, Site, SiteMember, TherapySession


@dataclass(frozen=True, slots=True)
class Scope:
    """What one caller may see: site ids (None: every site, the global admin)."""

    principal: Principal
    sites: frozenset[int] | None
    notes_sites: frozenset[int] | None
    """Where patients' notes and other free text are shown to the caller."""
    admin_sites: frozenset[int] | None
    """Where the caller manages users and reads the audit log."""
    site_names: tuple[str, ...] = ()
    """The names of the caller's own sites (memberships), sorted."""

    @property
    def is_global(self) -> bool:
        return self.sites is None

    def sees(self, site_id: int) -> bool:
        return self.sites is None or site_id in self.sites

    def sees_notes(self, site_id: int) -> bool:
        return self.notes_sites is None or site_id in self.notes_sites

    @property
    def manages_users(self) -> bool:
        """The global admin, or the admin of at least one site."""
        return self.admin_sites is None or bool(self.admin_sites)

    def patients_where(self) -> ColumnElement[bool]:
        """A filter of ``select(Patient)`` (or of a query joined to patients)."""
        return true() if self.sites is None else Patient.site_id.in_(sorted(self.sites))

    def sessions_where(self) -> ColumnElement[bool]:
        """A filter of ``select(TherapySession)``: the sessions of visible patients."""
        if self.sites is None:
            return true()
        return TherapySession.patient_id.in_(
            select(Patient.id).where(Patient.site_id.in_(sorted(self.sites)))
        )

    def require_notes(self, site_id: int) -> None:
        """Raises ForbiddenError (403) unless the caller may read and write free text there.

        Raises:
            ForbiddenError: a researcher who is not a therapist member of the site.
        """
        if not self.sees_notes(site_id):
            raise ForbiddenError(
                "notes: only a therapist of the patient's site may read or write them "
                "(a researcher needs a therapist membership of the site)"
            )


def scope_of(db: Session, principal: Principal) -> Scope:
    """The caller's scope, from their memberships (one small read)."""
    rows = db.execute(
        select(SiteMember.site_id, SiteMember.role, Site.name)
        .join(Site, Site.id == SiteMember.site_id)
        .where(SiteMember.user_id == principal.user_id)
    ).all()
    names = tuple(sorted(str(r[2]) for r in rows))
    if principal.role == "admin":
        return Scope(principal, None, None, None, names)
    sites = frozenset(int(r[0]) for r in rows)
    if principal.role == "therapist":
        notes = sites
    else:  # a researcher reads free text only where she is also a therapist member
        notes = frozenset(int(r[0]) for r in rows if r[1] == "therapist")
    admin = frozenset(int(r[0]) for r in rows if r[1] == "admin")
    return Scope(principal, sites, notes, admin, names)


def visible_patient(db: Session, scope: Scope, patient_id: int) -> Patient:
    """The patient, if the caller may see them.

    Raises:
        NotFoundError: no such patient, or one of a site the caller is not in (the same 404).
    """
    patient = db.get(Patient, patient_id)
    if patient is None or not scope.sees(patient.site_id):
        raise NotFoundError(f"patient {patient_id} does not exist")
    return patient


def visible_session(db: Session, scope: Scope, session_id: int) -> TherapySession:
    """The session, if the caller may see its patient.

    Raises:
        NotFoundError: no such session, or one of a patient the caller may not see.
    """
    row = db.execute(
        select(TherapySession.id, Patient.site_id)
        .join(Patient, Patient.id == TherapySession.patient_id)
        .where(TherapySession.id == session_id)
    ).first()
    if row is None or not scope.sees(int(row[1])):
        raise NotFoundError(f"session {session_id} does not exist")
    session = db.get(TherapySession, session_id)
    assert session is not None
    return session


def visible_device(db: Session, scope: Scope, device_id: int) -> Device:
    """The device, if it is of one of the caller's sites.

    Raises:
        NotFoundError: no such device, or one of a site the caller is not in (the same 404).
    """
    device = db.get(Device, device_id)
    if device is None or not scope.sees(device.site_id):
        raise NotFoundError(f"device {device_id} does not exist")
    return device


def session_site(db: Session, session_id: int) -> int | None:
    """The site of a session's patient (None: no such session)."""
    return db.scalar(
        select(Patient.site_id)
        .join(TherapySession, TherapySession.patient_id == Patient.id)
        .where(TherapySession.id == session_id)
    )
