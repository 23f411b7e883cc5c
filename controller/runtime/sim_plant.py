"""The simulated plant: the simulator's leg behind the :class:`~controller.runtime.plant.Plant`
interface, so the loop runs the same code on the simulator as on the drives."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.runtime.plant import Plant, PlantMeasurement
from controller.system.leg import SimulatedLeg, TickTruth
from controller.system.patient import StepImpedance
from controller.system.setup import SimulationSetup
from controller.types import JointState


class WorldLog:
    """The simulator's hidden truth, tick by tick, for runs that go through a plant.

    The loop only sees measurements; tests and ``exotutor simulate --plant`` also need what
    really happened (true angles, the patient's torque) to compute the same metrics as the
    simulator.
    """

    def __init__(self, ticks_per_step: int) -> None:
        self.ticks_per_step = ticks_per_step
        self.steps: list[dict[str, NDArray[np.float64]]] = []
        self.stiffness_nm_per_rad: list[NDArray[np.float64]] = []
        self.damping_nms_per_rad: list[NDArray[np.float64]] = []
        self.saturated_ticks = 0

    def begin_step(self, impedance: StepImpedance) -> None:
        n = self.ticks_per_step
        self.steps.append(
            {
                k: np.zeros((n, 3))
                for k in ("q", "qd", "tau_cmd", "tau_robot", "tau_act", "tau_user")
            }
        )
        self.stiffness_nm_per_rad.append(np.array(impedance.stiffness_nm_per_rad))
        self.damping_nms_per_rad.append(np.array(impedance.damping_nms_per_rad))

    def record(self, tick: int, truth: TickTruth) -> None:
        row = self.steps[-1]
        row["q"][tick] = truth.q_rad
        row["qd"][tick] = truth.qd_rad_s
        row["tau_cmd"][tick] = truth.tau_command_nm
        row["tau_robot"][tick] = truth.tau_robot_nm
        row["tau_act"][tick] = truth.tau_actuator_nm
        row["tau_user"][tick] = truth.tau_user_nm
        self.saturated_ticks += truth.saturated

    def array(self, name: str, steps: int) -> NDArray[np.float64]:
        """``name`` (q, qd, tau_cmd, tau_robot, tau_act, tau_user) of the first ``steps`` steps."""
        return np.stack([s[name] for s in self.steps[:steps]])


def warm_up(setup: SimulationSetup) -> None:
    """Run one tick of a throw-away leg, so the compiled period is loaded now.

    The first call of the numba kernels (:func:`controller.system.kernels.advance_period` and
    the dynamics it calls) loads them from the cache, or compiles them, 0.2 s to a few
    seconds: done inside a control tick it would overrun the tick and stop the host's
    heartbeat.
    """
    leg = SimulatedLeg(setup)
    leg.start_step(0)
    leg.measure()
    leg.apply(np.zeros(3))


class WorldStepper:
    """A :class:`SimulatedLeg` advanced one period at a time across step boundaries.

    This is the SYNC semantics both the :class:`SimPlant` and the drive emulator share:
    ``advance`` holds the command for one period, starts the next swing phase when one
    ends (with ``setup.schedule = "gait"``, first the stance that follows it:
    :meth:`SimulatedLeg.start_stance`, as many ticks as the loop's
    :class:`~controller.runtime.schedule.GaitSchedule` gives it), and samples the sensors.
    The world log keeps the swing ticks only (the simulator's result).
    """

    def __init__(self, setup: SimulationSetup, record: bool = False) -> None:
        self.leg = SimulatedLeg(setup)
        self.log = WorldLog(self.leg.ticks_per_step) if record else None
        self._step = 0
        self._stance = setup.schedule == "gait"
        warm_up(setup)

    def first(self) -> JointState:
        """Toe-off of the first step; its first sample."""
        self._begin(0)
        return self.leg.measure()

    def advance(self, command_nm: NDArray[np.float64]) -> tuple[JointState, TickTruth]:
        """Hold ``command_nm`` for one period; the next sample and what happened meanwhile."""
        tick, in_stance = self.leg.tick, self.leg.in_stance
        truth = self.leg.apply(command_nm)
        if self.log is not None and not in_stance:
            self.log.record(tick, truth)
        if self.leg.step_done:
            if self._stance and not in_stance:
                self.leg.start_stance()
            else:
                self._begin(self._step + 1)
        return self.leg.measure(), truth

    def _begin(self, index: int) -> None:
        self._step = index
        impedance = self.leg.start_step(index)
        if self.log is not None:
            self.log.begin_step(impedance)


class SimPlant(Plant):
    """The foundation simulator behind the plant interface; never reads the wall clock.

    Args:
        setup: the simulated patient, exoskeleton and sensors.
        record: keep the hidden truth in :attr:`log` (a :class:`WorldLog`).
    """

    kind = "sim"

    def __init__(self, setup: SimulationSetup | None = None, *, record: bool = False) -> None:
        super().__init__(setup)
        self.world = WorldStepper(self.setup, record)
        self._command = np.zeros(3)

    @property
    def log(self) -> WorldLog | None:
        return self.world.log

    def _start(self) -> PlantMeasurement:
        return PlantMeasurement(self.world.first(), np.zeros(3))

    def _read(self) -> PlantMeasurement:
        state, truth = self.world.advance(self._command)
        return PlantMeasurement(state, np.where(self._active, truth.tau_robot_nm, 0.0))

    def _write(self, command_nm: NDArray[np.float64]) -> None:
        self._command = command_nm

    def _stop(self) -> None:
        self._command = np.zeros(3)
