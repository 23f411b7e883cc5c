"""The patient + exoskeleton simulator of seed 002 chapter 5, swing phase by swing phase.

Each step simulates one swing phase, from toe-off (the leg starts on the reference) to heel
strike, at the control rate (200 Hz): the controller reads the leg's measured signals and its
torque is held for one tick (:class:`controller.system.leg.SimulatedLeg`); every tick is logged
into a :class:`controller.system.result.SimulationResult`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from controller.control.base import ControlContext, Controller
from controller.errors import ConfigError
from controller.system.leg import ControllerOutputError, SimulatedLeg
from controller.system.result import SimulationResult, measured_joint_torque
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

ProgressCallback = Callable[[int, int], None]


_LOGGED = (
    "q", "qd", "q_meas", "qd_meas", "tau_user", "tau_robot", "tau_act", "tau_cmd", "k_robot",
)  # fmt: skip


class Simulator:
    """Runs one controller against one simulated patient for a number of steps."""

    def __init__(self, setup: SimulationSetup, controller: Controller) -> None:
        self.setup = setup
        self.controller = controller
        self.leg = SimulatedLeg(setup)
        controller.attach(ControlContext(self.leg.model, setup.gait, setup.exoskeleton, setup.dt_s))

    def run(self, steps: int, progress: ProgressCallback | None = None) -> SimulationResult:
        """Simulate ``steps`` swing phases; ``progress(done, total)`` is called after each.

        Raises:
            ConfigError: ``steps`` outside 1-100000.
            ControllerOutputError: the controller returned a non-finite torque.
        """
        if not (1 <= steps <= 100_000):
            raise ConfigError(f"steps = {steps}: allowed range is 1-100000")
        s, leg = self.setup, self.leg
        n = leg.ticks_per_step
        log = {name: np.zeros((steps, n, 3)) for name in _LOGGED}
        k_patient = np.zeros((steps, 3, 2))
        b_patient = np.zeros((steps, 3, 2))
        t_s = np.zeros((steps, n))
        saturated = 0
        started = time.perf_counter()
        self.controller.reset()
        for step in range(steps):
            impedance = leg.start_step(step)
            k_patient[step] = impedance.stiffness_nm_per_rad
            b_patient[step] = impedance.damping_nms_per_rad
            rows = {k: v[step] for k, v in log.items()}
            self.controller.begin_step(step)
            for k in range(n):
                state = leg.measure()
                command = self.controller.step(state, leg.reference, s.dt_s)
                try:
                    truth = leg.apply(command)
                except ControllerOutputError as err:
                    raise ControllerOutputError(
                        f"controller {self.controller.kind!r}: {err}"
                    ) from err
                saturated += truth.saturated
                t_s[step, k] = state.t_s
                rows["q"][k] = truth.q_rad
                rows["qd"][k] = truth.qd_rad_s
                rows["q_meas"][k] = state.q_rad
                rows["qd_meas"][k] = state.qd_rad_s
                rows["tau_cmd"][k] = truth.tau_command_nm
                rows["tau_robot"][k] = truth.tau_robot_nm
                rows["tau_act"][k] = truth.tau_actuator_nm
                rows["tau_user"][k] = truth.tau_user_nm
                rows["k_robot"][k] = np.where(
                    s.exoskeleton.active_mask, self.controller.stiffness_nm_per_rad, 0.0
                )
            self.controller.end_step(self._step_record(step, t_s[step], rows))
            if progress is not None:
                progress(step + 1, steps)
        q_ref = np.array([r.q_rad for r in leg.references])
        qd_ref = np.array([r.qd_rad_s for r in leg.references])
        return SimulationResult(
            setup=s,
            controller_kind=self.controller.kind,
            t_s=t_s,
            phase=leg.tick_phase.copy(),
            subphase=leg.tick_subphase.copy(),
            q_rad=log["q"],
            qd_rad_s=log["qd"],
            q_measured_rad=log["q_meas"],
            qd_measured_rad_s=log["qd_meas"],
            q_desired_rad=q_ref,
            qd_desired_rad_s=qd_ref,
            tau_user_nm=log["tau_user"],
            tau_robot_nm=log["tau_robot"],
            tau_command_nm=log["tau_cmd"],
            tau_actuator_nm=log["tau_act"],
            robot_stiffness_nm_per_rad=log["k_robot"],
            patient_stiffness_nm_per_rad=k_patient,
            patient_damping_nms_per_rad=b_patient,
            saturated_ticks=saturated,
            wall_time_s=time.perf_counter() - started,
        )

    def _step_record(
        self, step: int, t_s: NDArray[np.float64], rows: dict[str, NDArray]
    ) -> StepRecord:
        leg = self.leg
        return StepRecord(
            index=step,
            t_s=t_s.copy(),
            phase=leg.tick_phase.copy(),
            subphase=leg.tick_subphase.copy(),
            q_rad=rows["q_meas"].copy(),
            qd_rad_s=rows["qd_meas"].copy(),
            q_desired_rad=np.array([r.q_rad for r in leg.references]),
            tau_robot_nm=measured_joint_torque(
                self.setup.exoskeleton, rows["tau_act"], rows["q_meas"], rows["qd_meas"]
            ),
        )
