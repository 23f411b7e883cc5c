"""Patients: the list, a new patient, one patient's record and its changes, their progress."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.deps import DB, ReadDB, Therapist
from backend.errors import ConflictError
from backend.schemas import PatientIn, PatientOut, PatientPatch
from sessions.errors import NotFoundError
from sessions.models import Patient
from sessions.progress import patient_progress
from sessions.repository import create_patient

router = APIRouter(prefix="/api", tags=["patients"])
PatientId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A patient's id")]


def _patient_out(p: Patient) -> PatientOut:
    return PatientOut(
        id=p.id,
        code=p.code,
        birth_year=p.birth_year,
        height_m=p.height_m,
        mass_kg=p.mass_kg,
        affected_side=p.affected_side,
        notes=p.impairment_notes,
        created_at=p.created_at,
    )


def _get_patient(db: Session, patient_id: int) -> Patient:
    patient = db.get(Patient, patient_id)
    if patient is None:
        raise NotFoundError(f"patient {patient_id} does not exist")
    return patient


@router.get("/patients", response_model=list[PatientOut])
def list_patients(_: Therapist, db: ReadDB) -> list[PatientOut]:
    return [_patient_out(p) for p in db.scalars(select(Patient).order_by(Patient.id))]


@router.post("/patients", response_model=PatientOut, status_code=201)
def add_patient(body: PatientIn, _: Therapist, db: DB) -> PatientOut:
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
    )
    return _patient_out(patient)


@router.get("/patients/{patient_id}", response_model=PatientOut)
def read_patient(patient_id: PatientId, _: Therapist, db: ReadDB) -> PatientOut:
    return _patient_out(_get_patient(db, patient_id))


@router.patch("/patients/{patient_id}", response_model=PatientOut)
def edit_patient(patient_id: PatientId, body: PatientPatch, _: Therapist, db: DB) -> PatientOut:
    patient = _get_patient(db, patient_id)
    for name, value in body.model_dump(exclude_unset=True).items():
        setattr(patient, "impairment_notes" if name == "notes" else name, value)
    db.flush()
    return _patient_out(patient)


@router.get("/patients/{patient_id}/progress")
def read_progress(patient_id: PatientId, _: Therapist, db: ReadDB) -> dict[str, Any]:
    """Per-session summaries, trends per week and the change since the previous session."""
    return patient_progress(db, _get_patient(db, patient_id)).as_dict()
