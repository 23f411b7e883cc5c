"""The plant interface, its factory, and the loop on the simulator against the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.errors import ConfigError
from controller.model.exoskeleton import Exoskeleton
from controller.runtime.plant import (
    PLANT_KINDS,
    PlantCommandError,
    PlantError,
    PlantStateError,
    make_plant,
    plant_class,
)
from controller.runtime.safety import SafetyLimits
from controller.runtime.sim_plant import SimPlant
from controller.sim.simulator import Simulator
from controller.sim.through_loop import simulate_through_loop
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup


def test_sim_plant_lifecycle_and_errors(setup: SimulationSetup) -> None:
    plant = SimPlant(setup)
    with pytest.raises(PlantStateError, match=r"read\(\) before start"):
        plant.read()
    first = plant.start()
    with pytest.raises(PlantStateError, match="already called"):
        plant.start()
    with pytest.raises(PlantCommandError, match="three finite torques"):
        plant.write([0.0, float("nan"), 0.0])
    with pytest.raises(PlantCommandError):
        plant.write([1.0, 2.0])
    # The hip is passive in the seed's set-up: its torque never reaches the leg.
    m = plant.step([25.0, 5.0, -3.0])
    assert m.tau_nm[0] == 0.0 and m.tau_nm[2] == 0.0 and m.tau_nm[1] == pytest.approx(5.0)
    assert m.state.t_s > first.state.t_s
    plant.stop()
    plant.stop()  # idempotent
    with pytest.raises(PlantStateError, match="after stop"):
        plant.write(np.zeros(3))
    assert isinstance(PlantStateError("x"), RuntimeError) and isinstance(
        PlantStateError("x"), PlantError
    )


def test_context_manager_stops(setup: SimulationSetup) -> None:
    with make_plant("sim", setup) as plant:
        plant.start()
        assert plant.running
    assert not plant.running


def test_factory_refuses_unknown_names_and_options(setup: SimulationSetup) -> None:
    with pytest.raises(ConfigError, match="plant = 'ethercat': allowed values are sim, can"):
        make_plant("ethercat", setup)
    with pytest.raises(ConfigError, match=r"plant\.speed: not an option of plant 'sim'"):
        make_plant("sim", setup, speed=3)
    with pytest.raises(ConfigError, match=r"can\.bitrate"):
        make_plant("can", setup, bitrate=125_000)
    assert set(PLANT_KINDS) == {"sim", "can", "can-emulator"}
    from controller.hardware.can_plant import CanPlant

    assert CanPlant is plant_class("can")


def test_can_plant_needs_an_encoder_for_each_passive_joint(setup: SimulationSetup) -> None:
    with pytest.raises(ConfigError, match=r"plant\.encoders\.hip"):
        make_plant("can", setup)
    hip_knee = SimulationSetup(exoskeleton=Exoskeleton.named("hip-knee"))
    with pytest.raises(ConfigError, match=r"can\.node_ids\.hip"):
        make_plant("can", hip_knee, node_ids={"knee": 1})


def test_the_loop_on_sim_plant_reproduces_the_simulator_exactly() -> None:
    # Two implementations of one closed loop: Simulator.run and the real-time loop (no
    # pacing) on a SimPlant. With limits that do not bind, every tick must be identical.
    setup = SimulationSetup(seed=4, patient=Patient.from_preset("severe"))
    loose = SafetyLimits(
        torque_rate_limit_nm_per_s=1e6,
        velocity_limit_rad_s=100.0,
        rom_deg={"hip": (-90, 90), "knee": (-10, 130), "ankle": (-60, 60)},
    )
    ref = Simulator(setup, FixedImpedance(40.0, 2.0)).run(4)
    via = simulate_through_loop(setup, FixedImpedance(40.0, 2.0), 4, "sim", safety=loose)
    np.testing.assert_array_equal(via.q_rad, ref.q_rad)
    np.testing.assert_array_equal(via.q_measured_rad, ref.q_measured_rad)
    np.testing.assert_array_equal(via.tau_command_nm, ref.tau_command_nm)
    np.testing.assert_array_equal(via.tau_user_nm, ref.tau_user_nm)
    np.testing.assert_array_equal(
        via.patient_stiffness_nm_per_rad, ref.patient_stiffness_nm_per_rad
    )


def test_controllers_that_learn_between_steps_see_the_same_steps_through_the_loop() -> None:
    # The per-step optimum learns from each StepRecord: the loop must hand it the same
    # record as the simulator (torque over the tick that starts at each sample, passive
    # springs at the measured angles), or the estimate and the next stiffness drift apart.
    from controller.control.optimal import PerStepOptimal
    from controller.model.exoskeleton import Exoskeleton

    class Recording(PerStepOptimal):
        def __init__(self) -> None:
            super().__init__()
            self.records: list = []

        def end_step(self, record) -> None:  # type: ignore[no-untyped-def]
            self.records.append(record)
            super().end_step(record)

    setup = SimulationSetup(
        seed=5, exoskeleton=Exoskeleton.named("knee"), patient=Patient.from_preset("moderate")
    )
    loose = SafetyLimits(
        torque_rate_limit_nm_per_s=1e6,
        velocity_limit_rad_s=100.0,
        rom_deg={"hip": (-90, 90), "knee": (-10, 130), "ankle": (-60, 60)},
    )
    direct, looped = Recording(), Recording()
    Simulator(setup, direct).run(3)
    simulate_through_loop(setup, looped, 3, "sim", safety=loose)
    # The first step ran under the same stiffness: its records must be identical.
    a, b = direct.records[0], looped.records[0]
    for field in ("phase", "subphase", "q_rad", "qd_rad_s", "q_desired_rad", "tau_robot_nm"):
        np.testing.assert_array_equal(getattr(b, field), getattr(a, field), err_msg=field)
    np.testing.assert_allclose(np.diff(b.t_s), np.diff(a.t_s), rtol=1e-9)
    # Same records, same decisions (up to the rounding of the time stamps' differences, which
    # the optimiser amplifies to ~1e-4 of the stiffness).
    np.testing.assert_allclose(np.array(looped.history), np.array(direct.history), rtol=1e-3)
