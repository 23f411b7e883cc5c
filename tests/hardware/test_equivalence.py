"""The CAN path closed loop (CanPlant + emulated EPOS4 on a virtual bus) against SimPlant."""

from __future__ import annotations

import numpy as np

from controller.control.base import FixedImpedance
from controller.hardware.emulator import DriveEmulator
from controller.hardware.settings import CanSettings
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import Plant, make_plant
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.sim.metrics import average, joint_metrics
from controller.sim.through_loop import simulate_through_loop
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup

STEPS = 4
# Quantisation of the CAN path with the emulator's defaults: torque in 1 ‰ of the rated
# 0.512871 N m, times the gear ratio 100 = 0.0513 N m at the knee (rounding <= 0.026 N m);
# knee angle in increments of 2 pi / (4096 x 100) = 15.3 µrad; velocity in 1 rpm at the
# motor = 1.05e-3 rad/s at the joint; passive joints' encoders 2 pi / 2**19 = 12 µrad.
# These perturb the closed loop by a few 1e-5 rad over a step (measured here: about 5e-5
# rad at the knee); the tolerances leave a factor of about 5 over that.
ANGLE_TOLERANCE_RAD = 3e-4
# One torque quantum (0.051 N m) plus K dq + B dqd of the controller (< 0.01 N m).
TORQUE_TOLERANCE_NM = 0.06


def _run(plant: Plant, setup: SimulationSetup) -> list[TelemetryFrame]:
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        plant, FixedImpedance(30.0, 2.0), setup, clock=ManualClock(), publish=frames.append
    )
    n = loop.phase.ticks_per_step
    loop.start()
    try:
        loop.run(STEPS * n)
        plant.read()  # let the world apply the last torque
    finally:
        loop.stop()
    return frames


def _stack(frames: list[TelemetryFrame], name: str) -> np.ndarray:
    return np.array([getattr(f, name) for f in frames])


def test_can_plant_with_the_emulator_matches_sim_plant(
    setup: SimulationSetup, settings: CanSettings
) -> None:
    sim = SimPlant(setup, record=True)
    sim_frames = _run(sim, setup)
    with DriveEmulator(setup, settings, record=True) as emulator:
        can_plant = make_plant("can", setup, settings=settings, encoders=emulator.encoders)
        can_frames = _run(can_plant, setup)
        can_log = emulator.log
    assert len(can_frames) == len(sim_frames) == STEPS * len(sim.world.leg.references)
    # What the controller saw and what it commanded, tick by tick.
    dq = np.abs(_stack(can_frames, "q_rad") - _stack(sim_frames, "q_rad"))
    assert dq.max() < ANGLE_TOLERANCE_RAD
    dtau = np.abs(_stack(can_frames, "tau_command_nm") - _stack(sim_frames, "tau_command_nm"))
    assert dtau.max() < TORQUE_TOLERANCE_NM
    # The torque really moved the knee (not a loop of zeros) ...
    assert np.abs(_stack(sim_frames, "tau_command_nm")[:, 1]).max() > 5.0
    # ... and the hidden truth of both worlds agrees as well.
    assert sim.log is not None and can_log is not None
    true_dq = np.abs(can_log.array("q", STEPS) - sim.log.array("q", STEPS))
    assert true_dq.max() < ANGLE_TOLERANCE_RAD
    # The drive's measured torque is the command, rounded to the torque quantum.
    tau_measured = _stack(can_frames, "tau_robot_nm")[1:, 1]
    assert np.abs(tau_measured - _stack(can_frames, "tau_command_nm")[:-1, 1]).max() < 0.026


def test_the_can_path_passes_the_simulator_closed_loop_check() -> None:
    # The foundation's check (seed 002 Table 10): a stiff robot tracks better than a
    # soft one, for an active and for a passive patient, on the CAN path as on the simulator.
    for participation in ("active", "passive"):
        setup = SimulationSetup(seed=2, patient=Patient.from_preset("healthy", participation))
        e_rms = {}
        for k in (20.0, 80.0):
            r = simulate_through_loop(
                setup, FixedImpedance(k, 2.0), 3, "can-emulator", plant_options={"record": True}
            )
            per_joint = joint_metrics(r.q_desired_rad, r.q_rad, r.tau_user_nm, r.tau_robot_nm, 3)
            e_rms[k] = average(per_joint, ("knee",)).e_rms_deg
        assert e_rms[80.0] < e_rms[20.0], (participation, e_rms)


def test_make_plant_can_emulator_is_self_contained() -> None:
    plant = make_plant("can-emulator", SimulationSetup(seed=1), tpdo_timeout_s=0.3)
    with plant:
        m = plant.start()
        assert np.isfinite(m.state.q_rad).all()
        assert m.tau_nm[1] == 0.0  # nothing was held before the first sample
        m2 = plant.step([0.0, 3.0, 0.0])  # hold 3 N m for one period, then sample
        assert abs(m2.tau_nm[1] - 3.0) < 0.026  # the drive's torque actual, quantised
        assert m2.state.q_rad[1] != m.state.q_rad[1]
    assert plant.emulator.syncs == 2
