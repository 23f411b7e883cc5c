"""From an API request to a stored session, and from a stored session to a runnable plan.

A session is stored with the scenario document it will run (``sessions.scenario["raw"]``,
the tables of a scenario file) so that it can be started later, restarted after a server
restart, and reported on with every value it ran with. The controller's kind and
parameters are the session's own columns: they change during a session (live tuning),
the rest of the scenario does not.
"""

from __future__ import annotations

from typing import Any

from backend.limits import DEFAULT_TORQUE_LIMIT_NM, InstallationLimits
from backend.runtime import SessionPlan
from backend.schemas import CLINICAL_ALPHA_RANGE, CLINICAL_BETA_RANGE, SessionIn
from backend.security import Principal
from backend.settings import Settings
from controller.control.base import make_controller
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.sim.scenario import apply_overrides, build_scenario
from sessions.models import Patient, TherapySession
from sessions.repository import effective_parameters

WEIGHTS = ("alpha", "beta")
CEILING = "stiffness_max_nm_per_rad"


class ForbiddenError(ConfigError):
    """The caller's role may not set this (the API answers 403)."""


def takes_weights(kind: str) -> bool:
    """Whether controller ``kind`` has the α/β cost weights (the optimising ones)."""
    return set(WEIGHTS) <= set(effective_parameters(kind, {}))


def check_weights_for_role(principal: Principal, alpha: float | None, beta: float | None) -> None:
    """Therapists set α and β within clinical bounds; researchers within the controller's.

    Raises:
        ConfigError: a value outside the caller's bounds (named, with the range).
    """
    if principal.may("researcher"):
        return
    for name, value, (low, high) in (
        ("alpha", alpha, CLINICAL_ALPHA_RANGE),
        ("beta", beta, CLINICAL_BETA_RANGE),
    ):
        if value is not None and not (low <= value <= high):
            raise ConfigError(
                f"{name} = {value:g}: allowed range for a therapist is {low:g}-{high:g} "
                "(a researcher may set any value the controller accepts)"
            )


def scenario_document(body: SessionIn, patient: Patient, settings: Settings) -> dict[str, Any]:
    """The scenario tables a session request describes (researchers' extra tables first)."""
    controller: dict[str, Any] = dict(body.controller.model_dump())
    for name in WEIGHTS:
        value = getattr(body, name)
        if value is not None:
            controller[name] = value
    if body.stiffness_max_nm_per_rad is not None:
        controller[CEILING] = body.stiffness_max_nm_per_rad
    subject: dict[str, float] = {}
    if patient.height_m is not None:
        subject["height_m"] = patient.height_m
    if patient.mass_kg is not None:
        subject["mass_kg"] = patient.mass_kg
    overrides: dict[str, Any] = {
        "seed": body.seed,
        "preset": body.preset,
        "exoskeleton": {"configuration": body.exoskeleton},
        "gait": {"speed_kmh": body.speed_kmh},
        "patient": {"participation": body.participation},
        "controller": controller,
        "simulation": {"control_rate_hz": settings.loop_rate_hz},
    }
    if subject:
        overrides["subject"] = subject
    if body.rom_deg:
        overrides["safety"] = {"rom_deg": {j: list(b) for j, b in body.rom_deg.items()}}
    return apply_overrides(dict(body.scenario or {}), overrides)


def check_request(body: SessionIn, principal: Principal) -> None:
    """What only a researcher may ask for, and weights on a controller without them.

    Raises:
        ForbiddenError: a therapist sending controller parameters or scenario tables.
        ConfigError: α/β out of the caller's bounds, or for a controller without weights.
    """
    extra = sorted(set(body.controller.model_dump()) - {"kind"})
    if not principal.may("researcher") and (extra or body.scenario):
        what = f"controller.{extra[0]}" if extra else "scenario"
        raise ForbiddenError(
            f"{what}: only a researcher may set controller parameters or scenario tables; "
            "a therapist chooses the controller kind, the preset, alpha and beta"
        )
    kind = body.controller.kind
    if (body.alpha is not None or body.beta is not None) and not takes_weights(kind):
        raise ConfigError(
            f"alpha, beta: controller {kind!r} has no cost weights (mpc and optimal have)"
        )
    check_weights_for_role(principal, body.alpha, body.beta)
    if body.stiffness_max_nm_per_rad is not None and CEILING not in effective_parameters(kind, {}):
        raise ConfigError(f"{CEILING}: controller {kind!r} has no stiffness ceiling")


def plan_for(session: TherapySession, settings: Settings) -> SessionPlan:
    """The plan a stored session runs: its scenario with its current controller, under the
    installation's limits (its torque limit lowered to theirs where it was higher)."""
    stored = dict(session.scenario or {})
    raw = dict(stored.get("raw", {}))
    raw["controller"] = {"kind": session.controller_kind, **dict(session.controller_params)}
    limits = InstallationLimits.from_settings(settings)
    active = dict(
        zip(JOINTS, build_scenario(raw).setup.exoskeleton.active_mask.tolist(), strict=True)
    )
    exo = dict(raw.get("exoskeleton", {}))
    exo["torque_limit_nm"] = min(
        float(exo.get("torque_limit_nm", DEFAULT_TORQUE_LIMIT_NM)), limits.torque_cap_nm(active)
    )
    raw["exoskeleton"] = exo
    scenario = build_scenario(raw)
    make_controller(scenario.controller_kind, scenario.controller_params)
    return SessionPlan(
        safety=limits.safety_limits(
            scenario.setup.torque_limit_nm, scenario.rom_deg, stale_ms=scenario.stale_ms
        ),
        scenario=scenario,
        duration_s=float(stored.get("duration_s", 300.0)),
        plant=settings.plant,
        plant_options=settings.can_plant_options(),
        realtime_priority=settings.loop_realtime_priority or None,
    )
