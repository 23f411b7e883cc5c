"""Simulated sessions: a whole :class:`~controller.system.result.SimulationResult` into the store.

Tests, benchmarks and the API's "simulate" button build realistic sessions this way: the
telemetry frames the loop would have streamed (:func:`controller.runtime.telemetry.frames_from_result`)
go into chunks exactly as the recorder stores them, and the per-step metrics come from the
simulator's true signals, so they equal what ``exotutor simulate`` reports (seed 002 eqs.
5.1-5.3). The patient's impedance stored per step is the one the simulator drew: a
simulation knows it exactly, where a live session has an estimate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from sqlalchemy.orm import Session

from controller.runtime.telemetry import PACKED_COLUMNS, frames_from_result
from controller.sim.scenario import Scenario
from controller.sim.summary import summarize
from controller.system.result import SimulationResult
from sessions.models import Patient, TherapySession, User
from sessions.repository import (
    CUSTOM_CONFIGURATION,
    add_step_metrics,
    create_session,
    get_session,
)
from sessions.stepmetrics import subphase_metrics
from sessions.telemetry import append_rows

_DAMPING = [
    PACKED_COLUMNS.index(f"robot_damping_nms_per_rad[{j}]") for j in ("hip", "knee", "ankle")
]

SCENARIO_KEYS = (
    "exoskeleton",
    "participation",
    "seed",
    "speed_kmh",
    "stride_time_s",
    "steps",
    "preset",
)
"""What :func:`describe_result` keeps of a run's summary: the parameters it ran with."""


def describe_result(result: SimulationResult, preset: str) -> dict[str, Any]:
    """The setup a run used, as stored in ``sessions.scenario``."""
    summary = summarize(result, preset)
    return {key: summary[key] for key in SCENARIO_KEYS}


def create_simulated_session(
    db: Session, patient: Patient, scenario: Scenario, *, therapist: User | None = None
) -> TherapySession:
    """A ``created`` session on the simulated plant, with the scenario's controller."""
    exo = scenario.setup.exoskeleton
    return create_session(
        db,
        patient,
        controller_kind=scenario.controller_kind,
        controller_params=dict(scenario.controller_params),
        exoskeleton_configuration=exo.name or CUSTOM_CONFIGURATION,
        plant="sim",
        therapist=therapist,
        preset=scenario.preset,
        scenario={
            "steps": scenario.steps,
            "seed": scenario.setup.seed,
            "preset": scenario.preset,
            "participation": scenario.setup.patient.participation.value,
            "speed_kmh": scenario.setup.gait.speed_kmh,
            "actuator": scenario.setup.actuator,
        },
    )


def record_simulation(
    db: Session,
    session_id: int,
    result: SimulationResult,
    *,
    robot_damping_nms_per_rad: ArrayLike | None = None,
    chunk_frames: int = 200,
) -> int:
    """Store a whole run as the session's telemetry and per-step metrics; returns frames.

    Args:
        robot_damping_nms_per_rad: the controller's damping, one value or per joint (the
            simulator does not log it; the frames then carry zeros and metrics NULL).
        chunk_frames: frames per stored chunk (200 = 1 s at 200 Hz, as the recorder).

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    rows = np.stack([frame.pack() for frame in frames_from_result(result)])
    steps, ticks, _ = result.q_rad.shape
    b_robot = None
    if robot_damping_nms_per_rad is not None:
        active = result.setup.exoskeleton.active_mask
        b = np.where(
            active, np.broadcast_to(np.asarray(robot_damping_nms_per_rad, float), (3,)), 0.0
        )
        rows[:, _DAMPING] = b
        b_robot = np.broadcast_to(b, (ticks, 3))
    session.telemetry_columns = list(PACKED_COLUMNS)
    append_rows(db, session_id, rows, chunk_frames)
    for s in range(steps):
        add_step_metrics(
            db,
            session_id,
            subphase_metrics(
                step=s,
                t_s=result.t_s[s],
                subphase=result.subphase,
                q_desired_rad=result.q_desired_rad,
                q_rad=result.q_rad[s],
                tau_user_nm=result.tau_user_nm[s],
                tau_robot_nm=result.tau_robot_nm[s],
                robot_stiffness_nm_per_rad=result.robot_stiffness_nm_per_rad[s],
                robot_damping_nms_per_rad=b_robot,
                patient_stiffness_nm_per_rad=result.patient_stiffness_nm_per_rad[s],
                patient_damping_nms_per_rad=result.patient_damping_nms_per_rad[s],
            ),
        )
    session.recorded_frames += rows.shape[0]
    db.flush()
    return int(rows.shape[0])
