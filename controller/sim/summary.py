"""The summary of a run that the CLI prints and later tools (sessions, reports) store."""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.model.conventions import JOINTS
from controller.sim.evaluation import estimates_summary
from controller.sim.metrics import LAST_STEPS, average, joint_metrics
from controller.system.result import SimulationResult


def summarize(result: SimulationResult, preset: str, last: int = LAST_STEPS) -> dict[str, Any]:
    """The JSON object of ``exotutor simulate --json``.

    ``metrics`` averages the actuated joints (seed 002 eqs. 5.1-5.3); ``per_joint`` lists every
    joint the exoskeleton has (active or passive). Means of the patient's drawn impedance are
    over all steps, per sub-phase.
    """
    setup = result.setup
    exo = setup.exoskeleton
    per_joint = joint_metrics(
        result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm, last
    )
    k_mean = result.patient_stiffness_nm_per_rad.mean(axis=0)
    b_mean = result.patient_damping_nms_per_rad.mean(axis=0)
    return {
        "controller": result.controller_kind,
        "preset": preset,
        "steps": result.steps,
        "metrics": average(per_joint, exo.active_joints).as_dict(),
        "per_joint": {j: per_joint[j].as_dict() for j in exo.present_joints},
        "metrics_last_steps": min(last, result.steps),
        "exoskeleton": {
            "configuration": exo.name,
            "modes": {j: m.value for j, m in zip(JOINTS, exo.modes, strict=True)},
            "actuator": setup.actuator,
        },
        "participation": setup.patient.participation.value,
        "seed": setup.seed,
        "speed_kmh": setup.gait.speed_kmh,
        "stride_time_s": setup.gait.stride_time_s,
        "patient_stiffness_mean_nm_per_rad": {
            j: [float(k_mean[i, 0]), float(k_mean[i, 1])] for i, j in enumerate(JOINTS)
        },
        "patient_damping_mean_nms_per_rad": {
            j: [float(b_mean[i, 0]), float(b_mean[i, 1])] for i, j in enumerate(JOINTS)
        },
        "robot_stiffness_final_nm_per_rad": {
            j: float(result.robot_stiffness_nm_per_rad[-1, -1, i])
            for i, j in enumerate(JOINTS)
            if j in exo.active_joints
        },
        "robot_stiffness_mean_nm_per_rad": {
            j: float(np.mean(result.robot_stiffness_nm_per_rad[..., i]))
            for i, j in enumerate(JOINTS)
            if j in exo.active_joints
        },
        **_schedule_summary(result),
        "estimates": estimates_summary(result),
        "saturated_ticks": result.saturated_ticks,
        "simulated_time_s": result.simulated_time_s,
        "walking_time_s": result.walking_time_s,
        "wall_time_s": result.wall_time_s,
    }


SEGMENT_LAST_STEPS = 6
"""Steps at the end of each scheduled segment over which its robot stiffness is averaged."""


def _schedule_summary(result: SimulationResult) -> dict[str, Any]:
    """``patient_schedule`` (only for a scheduled patient): each segment's start, preset and
    participation, and the robot's mean stiffness per actuated joint over the segment's last
    :data:`SEGMENT_LAST_STEPS` steps: whether assistance followed the patient."""
    setup = result.setup
    schedule = setup.patient.schedule
    if not schedule:
        return {}
    exo = setup.exoskeleton
    starts = [c.from_step for c in schedule] + [result.steps]
    segments = []
    for change, end in zip(schedule, starts[1:], strict=True):
        lo, hi = max(change.from_step, end - SEGMENT_LAST_STEPS), min(end, result.steps)
        k = result.robot_stiffness_nm_per_rad[lo:hi]
        segments.append(
            {
                "from_step": change.from_step,
                "preset": change.preset,
                "participation": change.participation.value,
                "robot_stiffness_last_steps_mean_nm_per_rad": {
                    j: float(np.mean(k[..., i])) if hi > lo else None
                    for i, j in enumerate(JOINTS)
                    if j in exo.active_joints
                },
            }
        )
    return {"patient_schedule": segments}
