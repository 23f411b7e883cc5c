"""A whole simulated session through the real-time loop, returned as the simulator's result.

The loop runs unpaced on a named plant that has a simulated world (the simulated plant, the
drive emulator), so a run through the CAN path can be compared with the simulator's own,
signal by signal, and summarised into the same JSON as ``exotutor simulate``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.control.base import Controller
from controller.errors import ConfigError
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import make_plant
from controller.runtime.safety import SafetyEvent, SafetyLimits
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.result import SimulationResult
from controller.system.setup import SimulationSetup
from controller.types import StepRecord


def simulate_through_loop(
    setup: SimulationSetup,
    controller: Controller,
    steps: int,
    plant: str = "sim",
    *,
    safety: SafetyLimits | None = None,
    progress: Callable[[int, int], None] | None = None,
    plant_options: Mapping[str, Any] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    on_event: Callable[[SafetyEvent], None] | None = None,
) -> SimulationResult:
    """Run ``steps`` swing phases through the real-time loop (no pacing) on a named plant.

    The simulator's result holds swing phases only, so the run walks ``schedule = "swing"``
    whatever ``setup`` says.

    ``on_step`` gets each finished step's record, as a live session's estimator does, and
    ``on_event`` each safety event, as a live session's recorder does.

    The result is the simulator's, so ``summarize`` gives the same JSON as
    ``exotutor simulate``: true signals from the plant's world log, measured ones and the
    robot stiffness from the loop's telemetry.

    Raises:
        ConfigError: ``steps`` outside 1-100000, or a plant without a simulated world.
        PlantError: the plant failed to come up.
    """
    if not (1 <= steps <= 100_000):
        raise ConfigError(f"steps = {steps}: allowed range is 1-100000")
    setup = replace(setup, schedule="swing")
    options = {"record": True, **dict(plant_options or {})}
    if plant == "can-emulator":
        options.setdefault("tpdo_timeout_s", 0.5)  # no pacing: allow for a loaded machine
    the_plant = make_plant(plant, setup, **options)
    log = getattr(the_plant, "log", None)
    if log is None:
        raise ConfigError(f"plant = {plant!r}: has no simulated world to report on")
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        the_plant,
        controller,
        setup,
        safety=safety,
        clock=ManualClock(),
        publish=frames.append,
        on_step=on_step,
        on_event=on_event,
    )
    n = loop.phase.ticks_per_step
    started = time.perf_counter()
    try:
        loop.start()

        def report() -> None:
            if progress is not None and loop.tick_index % n == 0:
                progress(loop.tick_index // n, steps)

        loop.run(steps * n, poll=report)
        the_plant.read()  # the world applies the last tick's torque (it logs it now)
    finally:
        loop.stop(finished=True)
    wall = time.perf_counter() - started
    shape = (steps, n, 3)

    def measured(name: str) -> NDArray[np.float64]:
        return np.array([getattr(f, name) for f in frames]).reshape(shape)

    refs = setup.reference_grid().references
    return SimulationResult(
        setup=setup,
        controller_kind=controller.kind,
        t_s=np.array([f.t_s for f in frames]).reshape(steps, n),
        phase=np.array([r.phase for r in refs]),
        subphase=np.array([r.subphase for r in refs], dtype=np.int8),
        q_rad=log.array("q", steps),
        qd_rad_s=log.array("qd", steps),
        q_measured_rad=measured("q_rad"),
        qd_measured_rad_s=measured("qd_rad_s"),
        q_desired_rad=np.array([r.q_rad for r in refs]),
        qd_desired_rad_s=np.array([r.qd_rad_s for r in refs]),
        tau_user_nm=log.array("tau_user", steps),
        tau_robot_nm=log.array("tau_robot", steps),
        tau_command_nm=log.array("tau_cmd", steps),
        tau_actuator_nm=log.array("tau_act", steps),
        robot_stiffness_nm_per_rad=measured("robot_stiffness_nm_per_rad"),
        patient_stiffness_nm_per_rad=np.stack(log.stiffness_nm_per_rad[:steps]),
        patient_damping_nms_per_rad=np.stack(log.damping_nms_per_rad[:steps]),
        saturated_ticks=log.saturated_ticks,
        wall_time_s=wall,
    )
