"""Patients: the list, a new patient, one patient's record and its changes, their progress.

Each patient belongs to one site; a caller sees only her sites' patients (others answer 404,
:data:`backend.deps.VisiblePatient`), and a researcher sees their notes only where she is also
a therapist member. Reading a record or the progress is recorded in the audit log.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.audit import Reads
from backend.deps import DB, ReadDB, Scoped, Therapist, VisiblePatient
from backend.errors import ConflictError
from backend.schemas import PatientIn, PatientOut, PatientPatch
from backend.scope import Scope
from controller.errors import ConfigError
from sessions.errors import NotFoundError
from sessions.models import Patient, Site
from sessions.progress import patient_progress
from sessions.repository import create_patient
from sessions.sites import default_site

router = APIRouter(prefix="/api", tags=["patients"])


def _patient_out(p: Patient, scope: Scope) -> PatientOut:
    return PatientOut(
        id=p.id,
        code=p.code,
        birth_year=p.birth_year,
        height_m=p.height_m,
        mass_kg=p.mass_kg,
        affected_side=p.affected_side,
        notes=p.impairment_notes if scope.sees_notes(p.site_id) else "",
        created_at=p.created_at,
        site=p.site.name,
    )


def _new_patients_site(db: Session, scope: Scope, name: str | None) -> Site:
    """Where a new patient goes: the named site if the caller is in it, else her only site.

    Raises:
        ConfigError: no site named and several (or none) to choose from, or a site the
            caller is not in (422 naming ``site``; a site elsewhere is not revealed).
    """
    if name is None:
        return default_site(db, None if scope.is_global else scope.site_names)
    site = db.scalar(select(Site).where(Site.name == name))
    if site is None or not scope.sees(site.id):
        mine = ", ".join(scope.site_names) or "none"
        raise ConfigError(f"site = {name!r}: not one of your sites ({mine})")
    return site


@router.get("/patients", response_model=list[PatientOut])
def list_patients(_: Therapist, scope: Scoped, db: ReadDB) -> list[PatientOut]:
    stmt = select(Patient).where(scope.patients_where()).order_by(Patient.id)
    return [_patient_out(p, scope) for p in db.scalars(stmt)]


@router.post("/patients", response_model=PatientOut, status_code=201)
def add_patient(body: PatientIn, _: Therapist, scope: Scoped, db: DB) -> PatientOut:
    site = _new_patients_site(db, scope, body.site)
    if db.scalar(select(Patient.id).where(Patient.code == body.code)) is not None:
        raise ConflictError(f"patient.code = {body.code!r}: already in use")
    patient = create_patient(
        db,
        body.code,
        birth_year=body.birth_year,
        affected_side=body.affected_side,
        impairment_notes=body.notes,
        height_m=body.height_m,
        mass_kg=body.mass_kg,
        site_id=site.id,
    )
    return _patient_out(patient, scope)


@router.get("/patients/{patient_id}", response_model=PatientOut)
def read_patient(
    patient_id: VisiblePatient, principal: Therapist, scope: Scoped, db: ReadDB, reads: Reads
) -> PatientOut:
    out = _patient_out(load_patient(db, patient_id), scope)
    reads.read_patient(principal.username, "patient", patient_id)
    return out


@router.patch("/patients/{patient_id}", response_model=PatientOut)
def edit_patient(
    patient_id: VisiblePatient, body: PatientPatch, _: Therapist, scope: Scoped, db: DB
) -> PatientOut:
    patient = load_patient(db, patient_id)
    changes = body.model_dump(exclude_unset=True)
    if "notes" in changes:
        scope.require_notes(patient.site_id)
    for name, value in changes.items():
        setattr(patient, "impairment_notes" if name == "notes" else name, value)
    db.flush()
    return _patient_out(patient, scope)


@router.get("/patients/{patient_id}/progress")
def read_progress(
    patient_id: VisiblePatient, principal: Therapist, db: ReadDB, reads: Reads
) -> dict[str, Any]:
    """Per-session summaries, trends per week and the change since the previous session."""
    out = patient_progress(db, load_patient(db, patient_id)).as_dict()
    reads.read_patient(principal.username, "progress", patient_id)
    return out


def load_patient(db: Session, patient_id: int) -> Patient:
    """The patient a VisiblePatient id names (404 if deleted since it was found)."""
    patient = db.get(Patient, patient_id)
    if patient is None:  # deleted since VisiblePatient found it
        raise NotFoundError(f"patient {patient_id} does not exist")
    return patient
