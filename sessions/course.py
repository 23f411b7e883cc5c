"""A course of therapy, simulated: sessions of a patient who recovers or regresses, each planned
from the ones before.

Every session runs as a live one would: through the real-time loop on the simulated plant
(:func:`controller.sim.through_loop.simulate_through_loop`), the patient's impedance of each
step estimated from what the encoders and the drive measured (the live server's estimator,
:func:`controller.estimation.impedance_ls.estimate_step_impedance`), and the frames, metrics,
estimates and safety events stored in a session store (a temporary SQLite database unless one
is given). The next session's settings are the plan's (:func:`sessions.planner.plan_for_patient`)
read back from that store.

**Recovery** ``R`` (per session, -1 < R < 1): the patient's stiffness at each joint and swing
sub-phase closes the fraction ``R`` of its remaining gap to the unimpaired range every session::

    K_n = K_healthy - (1 - R)^n (K_healthy - K_0)        (n = 0, 1, ...; ranges end-point-wise)

so ``R > 0`` recovers toward the ``healthy`` preset, ``R = 0`` stays the same and ``R < 0``
regresses (the gap grows by ``|R|`` of itself each session; stiffness stops at zero).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.control.base import Controller
from controller.errors import ConfigError
from controller.estimation.impedance_ls import estimate_step_impedance
from controller.model.conventions import JOINTS
from controller.runtime.safety import SafetyEvent
from controller.sim.scenario import Scenario, apply_overrides, build_scenario
from controller.sim.through_loop import simulate_through_loop
from controller.system.patient import PRESETS
from controller.system.result import SimulationResult
from controller.types import StepRecord
from sessions.db import Database, open_database
from sessions.models import Patient
from sessions.planner import Plan, PlanLimits, plan_for_patient
from sessions.progress import session_summary
from sessions.repository import add_safety_event, create_patient, get_patient, transition
from sessions.simulation import create_simulated_session, record_simulation

DEFAULT_CONTROLLER = "mpc"
"""The controller of the first session when the scenario names none (the server's default)."""
PLANNED = ("alpha", "beta", "stiffness_max_nm_per_rad")
"""Controller parameters the plan sets (when the controller has them)."""

Progress = Callable[[int, int, dict[str, Any]], None]


def patient_ranges(preset: str, recovery: float, n: int) -> dict[str, Any]:
    """``[patient.<joint>] stiffness_nm_per_rad`` of session ``n`` (module docstring).

    Raises:
        ConfigError: ``recovery`` outside (-1, 1) or an unknown preset.
    """
    if not (-1.0 < recovery < 1.0) or not math.isfinite(recovery):
        raise ConfigError(f"recovery = {recovery}: allowed range is -1 < R < 1")
    if preset not in PRESETS:
        raise ConfigError(f"preset = {preset!r}: allowed values are {', '.join(PRESETS)}")
    keep = (1.0 - recovery) ** n
    out: dict[str, Any] = {}
    for joint in JOINTS:
        start = PRESETS[preset][joint].stiffness_nm_per_rad
        healthy = PRESETS["healthy"][joint].stiffness_nm_per_rad
        out[joint] = {
            "stiffness_nm_per_rad": [
                [round(max(h - keep * (h - k), 0.0), 3) for k, h in zip(s, hs, strict=True)]
                for s, hs in zip(start, healthy, strict=True)
            ]
        }
    return out


@contextmanager
def _store(database: Database | None) -> Iterator[Database]:
    if database is not None:
        yield database
        return
    with tempfile.TemporaryDirectory(prefix="exotutor-course-") as tmp:
        db = open_database(f"sqlite:///{Path(tmp) / 'course.db'}", recover=False)
        try:
            yield db
        finally:
            db.close()


def _with_estimates(
    result: SimulationResult, estimates: list[np.ndarray | None]
) -> SimulationResult:
    """The run with the estimator's per-step patient stiffness in place of the drawn truth
    (NaN where a step gave no estimate), so the store holds what a live session would."""
    k = np.stack(
        [e if e is not None else np.full((3, 2), np.nan) for e in estimates[: result.steps]]
    )
    return replace(result, patient_stiffness_nm_per_rad=k)


def _run_session(
    store: Database, patient_id: int, scenario: Scenario, controller: Controller
) -> tuple[int, np.ndarray, list[SafetyEvent]]:
    """One session as a live one: created, run through the loop with each step estimated,
    stored (frames, metrics, the estimates, safety events) and completed. Returns its id, the
    simulator's true patient stiffness (steps, 3, 2) and its safety events."""
    setup = scenario.setup
    model = setup.leg_model()
    estimates: list[np.ndarray | None] = []
    events: list[SafetyEvent] = []

    def estimate(record: StepRecord) -> None:
        try:
            found = estimate_step_impedance(record, model, setup.exoskeleton)
            estimates.append(found.stiffness_nm_per_rad)
        except ConfigError:
            estimates.append(None)

    with store.transaction() as db:
        owner = db.get(Patient, patient_id)
        assert owner is not None
        session_id = create_simulated_session(db, owner, scenario).id
        transition(db, session_id, "running")
    result = simulate_through_loop(
        setup, controller, scenario.steps, on_step=estimate, on_event=events.append
    )
    with store.transaction() as db:
        record_simulation(
            db,
            session_id,
            _with_estimates(result, estimates),
            robot_damping_nms_per_rad=getattr(controller, "damping_nms_per_rad", None),
        )
        for e in events:
            add_safety_event(
                db,
                session_id,
                e.kind,
                e.t_s,
                joint=e.joint or None,
                value=e.value if math.isfinite(e.value) else None,
                limit=e.limit if math.isfinite(e.limit) else None,
                message=e.message,
            )
        transition(db, session_id, "completed", reason="simulation finished")
    return session_id, result.patient_stiffness_nm_per_rad, events


def _settings_of(
    raw: Mapping[str, Any], controller_kind: str, params: Mapping[str, Any]
) -> dict[str, Any]:
    return {
        "controller": controller_kind,
        **{k: params.get(k) for k in PLANNED},
        "speed_kmh": float((raw.get("gait") or {}).get("speed_kmh", 1.9)),
    }


def _next_raw(raw: dict[str, Any], plan: Plan) -> dict[str, Any]:
    values = plan.values()
    controller = {"kind": values["controller"]}
    controller.update({k: values[k] for k in PLANNED if values.get(k) is not None})
    return apply_overrides(
        raw, {"controller": controller, "gait": {"speed_kmh": values["speed_kmh"]}}
    )


def simulate_course(
    raw: Mapping[str, Any],
    *,
    preset: str,
    sessions: int,
    recovery: float,
    seed: int = 1,
    steps: int | None = None,
    database: Database | None = None,
    patient: str | None = None,
    limits: PlanLimits | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Simulate ``sessions`` sessions; returns per session the settings, estimates, outcomes
    and the plan made after it.

    Args:
        raw: a scenario document (the tables of a scenario file); its ``[patient.*]``
            stiffness is replaced per session by the course's.
        seed: session ``n`` runs with seed ``seed + n``.
        steps: steps per session (default the scenario's).
        database: the store (default a temporary SQLite database, removed afterwards).
        patient: the code of a stored patient whose course it is (default a new patient).

    Raises:
        ConfigError: a bad count, recovery or scenario value.
    """
    if not (1 <= sessions <= 100):
        raise ConfigError(f"sessions = {sessions}: allowed range is 1-100")
    base = dict(raw)
    if "kind" not in (base.get("controller") or {}):
        base = apply_overrides(base, {"controller": {"kind": DEFAULT_CONTROLLER}})
    if steps is not None:
        base = apply_overrides(base, {"steps": steps})
    base = apply_overrides(base, {"preset": preset})
    out: list[dict[str, Any]] = []
    with _store(database) as store:
        with store.transaction() as db:
            if patient is not None:
                patient_id = get_patient(db, patient).id
            else:
                patient_id = create_patient(db, f"course-{preset}-{seed}").id
        raw_n = base
        for n in range(sessions):
            raw_n = apply_overrides(
                raw_n, {"seed": seed + n, "patient": patient_ranges(preset, recovery, n)}
            )
            scenario = build_scenario(raw_n)
            controller = scenario.make_controller()
            session_id, truth, events = _run_session(store, patient_id, scenario, controller)
            with store.transaction() as db:
                summary = session_summary(db, session_id)
                owner = db.get(Patient, patient_id)
                assert owner is not None
                plan = plan_for_patient(db, owner, limits)
            joint = plan.joint
            j = JOINTS.index(joint)
            s = summary.joints[joint]
            entry = {
                "session": n + 1,
                "session_id": session_id,
                "seed": seed + n,
                "steps": scenario.steps,
                "settings": _settings_of(
                    raw_n, scenario.controller_kind, controller_params(controller, scenario)
                ),
                "joint": joint,
                "estimates": {
                    "patient_stiffness_nm_per_rad": list(
                        s.patient_stiffness_by_subphase_nm_per_rad
                    ),
                    "patient_stiffness_true_nm_per_rad": [
                        float(np.mean(truth[:, j, 0])),
                        float(np.mean(truth[:, j, 1])),
                    ],
                },
                "outcomes": {
                    "robot_stiffness_nm_per_rad": s.robot_stiffness_nm_per_rad,
                    "e_rms_deg": s.e_rms_deg,
                    "tau_robot_rms_nm": s.tau_robot_rms_nm,
                    "tau_user_rms_nm": s.tau_user_rms_nm,
                    "safety_events": len(events),
                },
                "plan": plan.as_dict(),
            }
            out.append(entry)
            if progress is not None:
                progress(n + 1, sessions, entry)
            raw_n = _next_raw(raw_n, plan)
    first = out[0]["outcomes"]["robot_stiffness_nm_per_rad"] or 0.0
    last = out[-1]["outcomes"]["robot_stiffness_nm_per_rad"] or 0.0
    return {
        "preset": preset,
        "recovery": recovery,
        "sessions": out,
        "robot_stiffness_change": (last - first) / first if first else None,
    }


def controller_params(controller: Controller, scenario: Scenario) -> dict[str, Any]:
    """The planned parameters the controller runs with (its own values, defaults included)."""
    params = getattr(controller, "params", None)
    found = {k: getattr(params, k) for k in PLANNED if params is not None and hasattr(params, k)}
    found.update({k: v for k, v in scenario.controller_params.items() if k in PLANNED})
    return {k: float(v) for k, v in found.items()}
