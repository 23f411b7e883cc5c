"""The plan for a patient's next session: proposed from their stored sessions, then accepted or
changed by the therapist; each step stored (``session_plans``) and audited.

``GET /api/patients/{id}/plan`` proposes (:func:`sessions.planner.plan_for_patient`, bounded by
the installation's stiffness ceiling and the clinical α/β ranges); asking again with nothing
new returns the same stored proposal. ``POST /api/patients/{id}/plan/{plan_id}/decision``
records ``accept`` (the proposal as it stands) or ``change`` (the settings the therapist took).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path
from pydantic import BaseModel, ConfigDict
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.audit import record
from backend.deps import DB, AppSettings, Therapist, VisiblePatient
from backend.errors import ConflictError
from backend.limits import InstallationLimits
from backend.routes.patients import load_patient
from backend.schemas import CLINICAL_ALPHA_RANGE, CLINICAL_BETA_RANGE, DURATION_RANGE_S
from controller.model.gait import SPEED_RANGE_KMH
from sessions.errors import NotFoundError
from sessions.models import SessionPlan, utcnow
from sessions.planner import PlanLimits, plan_for_patient

router = APIRouter(prefix="/api", tags=["next_session"])
PlanId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A plan's id")]


class DecisionIn(BaseModel):
    """``accept``: the proposal as it stands; ``change``: the settings the therapist took."""

    model_config = ConfigDict(extra="forbid")
    action: Literal["accept", "change"]
    settings: dict[str, Any] | None = None


def _out(plan: SessionPlan) -> dict[str, Any]:
    return {
        "id": plan.id,
        "patient_id": plan.patient_id,
        "status": plan.status,
        "proposed_at": plan.proposed_at.isoformat(),
        "decided_by": plan.decided_by,
        "accepted_settings": plan.settings,
        **plan.proposal,
    }


def _limits(settings: AppSettings) -> PlanLimits:
    return PlanLimits(
        stiffness_max_nm_per_rad=InstallationLimits.from_settings(
            settings
        ).stiffness_max_nm_per_rad,
        alpha_range=CLINICAL_ALPHA_RANGE,
        beta_range=CLINICAL_BETA_RANGE,
        speed_range_kmh=SPEED_RANGE_KMH,
        duration_range_s=DURATION_RANGE_S,
    )


def _get_plan(db: Session, patient_id: int, plan_id: int) -> SessionPlan:
    plan = db.get(SessionPlan, plan_id)
    if plan is None or plan.patient_id != patient_id:
        raise NotFoundError(f"plan {plan_id} of patient {patient_id} does not exist")
    return plan


@router.get("/patients/{patient_id}/plan")
def propose_plan(
    patient_id: VisiblePatient, who: Therapist, db: DB, settings: AppSettings
) -> dict[str, Any]:
    """The next session's settings, each with its reason, trend, bound and the step rule."""
    patient = load_patient(db, patient_id)
    proposal = plan_for_patient(db, patient, _limits(settings)).as_dict()
    latest = db.scalar(
        select(SessionPlan)
        .where(SessionPlan.patient_id == patient_id)
        .order_by(SessionPlan.id.desc())
        .limit(1)
    )
    if latest is not None and latest.status == "proposed" and latest.proposal == proposal:
        return _out(latest)
    plan = SessionPlan(
        patient_id=patient_id,
        based_on_session_id=proposal["based_on_session_id"],
        proposed_to=who.username,
        proposal=proposal,
        status="proposed",
    )
    db.add(plan)
    db.flush()
    record(
        db,
        who.username,
        "plan_proposed",
        f"patient {patient_id}",
        {"plan_id": plan.id, "settings": {k: v["value"] for k, v in proposal["settings"].items()}},
    )
    return _out(plan)


@router.post("/patients/{patient_id}/plan/{plan_id}/decision")
def decide_plan(
    patient_id: VisiblePatient, plan_id: PlanId, body: DecisionIn, who: Therapist, db: DB
) -> dict[str, Any]:
    """Record what the therapist made of a proposal (once; a later plan is asked for anew)."""
    load_patient(db, patient_id)
    plan = _get_plan(db, patient_id, plan_id)
    if plan.status != "proposed":
        raise ConflictError(f"plan {plan_id} was already {plan.status}")
    proposed = {k: v["value"] for k, v in plan.proposal["settings"].items()}
    taken = dict(proposed)
    if body.action == "change":
        taken.update(body.settings or {})
    changed = sorted(k for k in taken if taken.get(k) != proposed.get(k))
    plan.status = "accepted" if body.action == "accept" or not changed else "changed"
    plan.settings = taken
    plan.decided_at = utcnow()
    plan.decided_by = who.username
    record(
        db,
        who.username,
        f"plan_{plan.status}",
        f"patient {patient_id}",
        {"plan_id": plan.id, "proposed": proposed, "settings": taken, "changed": changed},
    )
    db.flush()
    return _out(plan)
