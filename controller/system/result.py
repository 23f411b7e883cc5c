"""The record of a run: every tick of every swing phase, true and measured (:class:`SimulationResult`).

The simulator and the loop's offline runs produce it; estimators, summaries, exports and the
store read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.model.exoskeleton import Exoskeleton
from controller.system.setup import SimulationSetup


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """Every tick of every simulated swing phase. Arrays are (steps, ticks, 3) unless noted.

    ``q_rad``/``qd_rad_s`` are the true state; ``q_measured_rad``/``qd_measured_rad_s`` what the
    controller saw. Torques are N m in the model convention; ``tau_robot_nm`` is what reached
    the joint (actuator output plus passive springs), ``tau_command_nm`` what was commanded.
    """

    setup: SimulationSetup
    controller_kind: str
    t_s: NDArray[np.float64]  # (steps, ticks): time of the session, stance included
    phase: NDArray[np.float64]  # (ticks,)
    subphase: NDArray[np.int8]  # (ticks,)
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    q_measured_rad: NDArray[np.float64]
    qd_measured_rad_s: NDArray[np.float64]
    q_desired_rad: NDArray[np.float64]  # (ticks, 3)
    qd_desired_rad_s: NDArray[np.float64]  # (ticks, 3)
    tau_user_nm: NDArray[np.float64]
    tau_robot_nm: NDArray[np.float64]
    tau_command_nm: NDArray[np.float64]
    tau_actuator_nm: NDArray[np.float64]  # what the actuators delivered (no passive springs)
    robot_stiffness_nm_per_rad: NDArray[np.float64]
    patient_stiffness_nm_per_rad: NDArray[np.float64]  # (steps, 3, 2) drawn per step
    patient_damping_nms_per_rad: NDArray[np.float64]  # (steps, 3, 2)
    saturated_ticks: int
    wall_time_s: float

    @property
    def steps(self) -> int:
        return self.q_rad.shape[0]

    @property
    def tau_robot_measured_nm(self) -> NDArray[np.float64]:
        """(steps, ticks, 3): the joint torque as the exoskeleton knows it (see
        :func:`measured_joint_torque`); what estimators may use."""
        return measured_joint_torque(
            self.setup.exoskeleton,
            self.tau_actuator_nm,
            self.q_measured_rad,
            self.qd_measured_rad_s,
        )

    @property
    def simulated_time_s(self) -> float:
        """Time the run simulated: its ticks (the simulator's result holds swing phases)."""
        return float(self.t_s.size) * self.setup.dt_s

    @property
    def walking_time_s(self) -> float:
        """Walking time the run stands for: whole strides, stance included."""
        return self.steps * self.setup.gait.stride_time_s


def measured_joint_torque(
    exoskeleton: Exoskeleton,
    tau_actuator_nm: NDArray[np.float64],
    q_measured_rad: NDArray[np.float64],
    qd_measured_rad_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The joint torque the exoskeleton can know (arrays ``(..., 3)``): what its actuators
    delivered, plus its passive springs evaluated at the *measured* angles (a real device has
    no other)."""
    return tau_actuator_nm + exoskeleton.passive_torque(q_measured_rad, qd_measured_rad_s)
