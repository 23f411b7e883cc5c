"""A session as a FHIR R4 ``Bundle``, for the clinic's record system.

The bundle (type ``collection``) holds:

* a pseudonymous ``Patient``: the patient's code as its only identifier (no name, no birth
  date: what the rest of exotutor's exports leave out, :mod:`sessions.reports`);
* a ``Procedure`` for the session: robot-assisted gait training, its period, status and the
  therapist's notes;
* one ``Observation`` per figure of :mod:`sessions.outcomes`, ``partOf`` the procedure, each
  with a UCUM unit: steps (LOINC 55423-8), walking time (LOINC 55411-3, exercise duration),
  and, where LOINC has no code, our own code system :data:`METRIC_SYSTEM`: cadence, distance,
  assistance, and per joint the tracking error (seed 002 eq. 5.1) and the patient's share of
  the joint torque.

It is built as plain JSON and validated with ``fhir.resources`` (its R4B models: R4B changed
none of these four resources from R4, so an R4 server reads them as they are). Identifiers
are UUIDs derived from the session, so the same session always gives the same bundle.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy.orm import Session

from sessions.outcomes import session_outcome
from sessions.repository import get_session

LOINC = "http://loinc.org"
UCUM = "http://unitsofmeasure.org"
METRIC_SYSTEM = "urn:exotutor:fhir:gait-metric"
"""Codes of the figures LOINC has none for."""
PATIENT_CODE_SYSTEM = "urn:exotutor:patient-code"
_NAMESPACE = uuid.UUID("6c1f9e3e-5b1d-4f77-9a0e-2d4b8c6f0a11")

_STATUS = {
    "completed": "completed",
    "interrupted": "stopped",
    "aborted": "not-done",
    "created": "preparation",
    "starting": "preparation",
    "running": "in-progress",
    "paused": "on-hold",
}
"""A session's state as a FHIR ``Procedure.status``."""


def _uid(*parts: object) -> str:
    return "urn:uuid:" + str(uuid.uuid5(_NAMESPACE, "/".join(str(p) for p in parts)))


def _when(value: datetime | None) -> str | None:
    return None if value is None else value.astimezone(UTC).isoformat(timespec="seconds")


def _quantity(value: float, unit: str, code: str) -> dict[str, Any]:
    return {"value": round(float(value), 4), "unit": unit, "system": UCUM, "code": code}


def bundle(db: Session, session_id: int) -> dict[str, Any]:
    """The session's bundle as FHIR JSON, validated (see the module docstring).

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    outcome = session_outcome(db, session)
    patient_url = _uid("patient", session.patient.code)
    procedure_url = _uid("session", session.id)
    period = {
        k: v
        for k, v in (("start", _when(session.started_at)), ("end", _when(session.ended_at)))
        if v is not None
    }
    patient = {
        "resourceType": "Patient",
        "identifier": [{"system": PATIENT_CODE_SYSTEM, "value": session.patient.code}],
    }
    procedure: dict[str, Any] = {
        "resourceType": "Procedure",
        "identifier": [{"system": "urn:exotutor:session", "value": str(session.id)}],
        "status": _STATUS.get(session.state, "unknown"),
        "code": {"text": "Robot-assisted gait training (lower-limb exoskeleton)"},
        "subject": {"reference": patient_url},
    }
    if period:
        procedure["performedPeriod"] = period
    if session.notes:
        procedure["note"] = [{"text": session.notes}]
    if session.end_reason:
        procedure["statusReason"] = {"text": session.end_reason}

    observations: list[dict[str, Any]] = []

    def observe(
        key: str,
        coding: dict[str, str],
        text: str,
        quantity: dict[str, Any],
        body_site: str | None = None,
    ) -> None:
        resource: dict[str, Any] = {
            "resourceType": "Observation",
            "status": "final" if session.state == "completed" else "preliminary",
            "category": [
                {
                    "coding": [
                        {
                            "system": "http://terminology.hl7.org/CodeSystem/observation-category",
                            "code": "activity",
                            "display": "Activity",
                        }
                    ]
                }
            ],
            "code": {"coding": [coding], "text": text},
            "subject": {"reference": patient_url},
            "partOf": [{"reference": procedure_url}],
            "valueQuantity": quantity,
        }
        if period:
            resource["effectivePeriod"] = period
        if body_site:
            resource["bodySite"] = {"text": body_site}
        observations.append({"fullUrl": _uid("session", session.id, key), "resource": resource})

    def ours(code: str, display: str) -> dict[str, str]:
        return {"system": METRIC_SYSTEM, "code": code, "display": display}

    observe(
        "steps",
        {
            "system": LOINC,
            "code": "55423-8",
            "display": "Number of steps in unspecified time Pedometer",
        },
        "Steps (both legs)",
        _quantity(outcome.steps, "steps", "{steps}"),
    )
    if outcome.walking_time_s is not None:
        observe(
            "walking-time",
            {"system": LOINC, "code": "55411-3", "display": "Exercise duration"},
            "Walking time",
            _quantity(outcome.walking_time_s / 60.0, "min", "min"),
        )
    if outcome.cadence_steps_per_min is not None:
        observe(
            "cadence",
            ours("cadence", "Cadence"),
            "Cadence (steps of both legs per minute)",
            _quantity(outcome.cadence_steps_per_min, "steps/min", "/min"),
        )
    if outcome.distance_m is not None:
        observe(
            "distance",
            ours("distance", "Walking distance on the treadmill"),
            "Walking distance",
            _quantity(outcome.distance_m, "m", "m"),
        )
    if outcome.assistance_pct is not None:
        observe(
            "assistance",
            ours("assistance", "Robot assistance level"),
            "Assistance: robot stiffness as a share of its maximum",
            _quantity(outcome.assistance_pct, "%", "%"),
        )
    for joint, j in outcome.joints.items():
        if j.e_rms_deg is not None:
            observe(
                f"e-rms-{joint}",
                ours("tracking-error-rms", "Tracking error RMS over the swing phase"),
                f"{joint.capitalize()} tracking error (RMS from the reference gait)",
                _quantity(j.e_rms_deg, "deg", "deg"),
                body_site=f"{joint} joint",
            )
        if j.effort_pct is not None:
            observe(
                f"effort-{joint}",
                ours("patient-effort-share", "Patient's share of the joint torque"),
                f"{joint.capitalize()} patient effort (share of the joint torque)",
                _quantity(j.effort_pct, "%", "%"),
                body_site=f"{joint} joint",
            )

    document = {
        "resourceType": "Bundle",
        "id": str(uuid.uuid5(_NAMESPACE, f"bundle/{session.id}")),
        "type": "collection",
        "timestamp": _when(session.ended_at or session.created_at),
        "entry": [
            {"fullUrl": patient_url, "resource": patient},
            {"fullUrl": procedure_url, "resource": procedure},
            *observations,
        ],
    }
    validate(document)
    return document


def validate(document: dict[str, Any]) -> Any:
    """The document parsed by ``fhir.resources``' Bundle model (raises when it is not valid
    FHIR: a missing required element, a wrong type, an unknown element)."""
    from fhir.resources.R4B.bundle import Bundle

    return Bundle.model_validate(document)
