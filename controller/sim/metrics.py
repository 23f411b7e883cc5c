"""Assist-as-needed metrics of seed 002 eqs. 5.1-5.3 (and 7.1-7.3 for one actuated joint).

For each of the last ``n`` steps and each joint, the RMS over the swing samples of the
tracking error (deg), the patient's torque and the robot's torque (N m); averaged over the
steps. The headline numbers average those per-joint values over the *actuated* joints
(eq. 5.1 averages over the three joints of a fully actuated leg; with only the knee actuated it
is the knee's value, eq. 7.1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS

LAST_STEPS = 10


@dataclass(frozen=True, slots=True)
class JointMetrics:
    e_rms_deg: float
    tau_user_rms_nm: float
    tau_robot_rms_nm: float

    def as_dict(self) -> dict[str, float]:
        return {
            "e_rms_deg": self.e_rms_deg,
            "tau_user_rms_nm": self.tau_user_rms_nm,
            "tau_robot_rms_nm": self.tau_robot_rms_nm,
        }


def rms_per_step(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """RMS over the ticks of each step: (steps, ticks, 3) -> (steps, 3)."""
    return np.sqrt(np.mean(np.square(x), axis=1))


def joint_metrics(
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    tau_user_nm: NDArray[np.float64],
    tau_robot_nm: NDArray[np.float64],
    last: int = LAST_STEPS,
) -> dict[str, JointMetrics]:
    """Per-joint metrics over the last ``last`` steps (all steps if there are fewer).

    Args:
        q_desired_rad: (ticks, 3) or (steps, ticks, 3).
        q_rad, tau_user_nm, tau_robot_nm: (steps, ticks, 3).

    Raises:
        ConfigError: ``last`` below 1.
    """
    if last < 1:
        raise ConfigError(f"metrics.last_steps = {last}: must be at least 1")
    window = slice(-min(last, q_rad.shape[0]), None)
    q_d = np.broadcast_to(q_desired_rad, q_rad.shape)[window]
    e = np.rad2deg(rms_per_step(q_d - q_rad[window])).mean(axis=0)
    tu = rms_per_step(tau_user_nm[window]).mean(axis=0)
    tr = rms_per_step(tau_robot_nm[window]).mean(axis=0)
    return {
        joint: JointMetrics(float(e[i]), float(tu[i]), float(tr[i]))
        for i, joint in enumerate(JOINTS)
    }


def average(per_joint: dict[str, JointMetrics], joints: Sequence[str]) -> JointMetrics:
    """The mean of the per-joint metrics over ``joints`` (eqs. 5.1-5.3)."""
    chosen = [per_joint[j] for j in joints]
    return JointMetrics(
        float(np.mean([m.e_rms_deg for m in chosen])),
        float(np.mean([m.tau_user_rms_nm for m in chosen])),
        float(np.mean([m.tau_robot_rms_nm for m in chosen])),
    )


def assistive_torque_rms_nm(
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    robot_stiffness_nm_per_rad: NDArray[np.float64],
    last: int = LAST_STEPS,
) -> NDArray[np.float64]:
    """Per joint (3,), the RMS of the robot's spring torque ``K_r (q_d - q)`` over the last
    ``last`` steps (mean of the per-step RMS, as eq. 5.3).

    The assistance itself: the damper's ``-B_r q'`` is the same law for every patient and
    grows with the patient's own speed, so the whole robot torque (eq. 5.3) of a milder, faster
    patient can exceed a weaker one's at high damping although the robot helps them less.

    Raises:
        ConfigError: ``last`` below 1.
    """
    return assistive_torque_per_step_nm(
        q_desired_rad, q_rad, robot_stiffness_nm_per_rad, last
    ).mean(axis=0)


def assistive_torque_per_step_nm(
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    robot_stiffness_nm_per_rad: NDArray[np.float64],
    last: int = LAST_STEPS,
) -> NDArray[np.float64]:
    """(steps, 3): each of the last ``last`` steps' RMS spring torque ``K_r (q_d - q)``, whose
    mean is :func:`assistive_torque_rms_nm` (its spread, how much it moves from step to step).

    Raises:
        ConfigError: ``last`` below 1.
    """
    if last < 1:
        raise ConfigError(f"metrics.last_steps = {last}: must be at least 1")
    window = slice(-min(last, q_rad.shape[0]), None)
    q_d = np.broadcast_to(q_desired_rad, q_rad.shape)[window]
    spring = robot_stiffness_nm_per_rad[window] * (q_d - q_rad[window])
    return rms_per_step(spring)
