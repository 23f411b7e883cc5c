"""What the setup determines without a simulated world: the leg model and the reference grid
the live path uses are the simulated leg's own."""

from __future__ import annotations

import numpy as np

from controller.model.anthropometry import Subject
from controller.model.exoskeleton import Exoskeleton
from controller.runtime.schedule import SwingSchedule
from controller.system.leg import SimulatedLeg
from controller.system.setup import SimulationSetup


def test_the_reference_grid_samples_the_gait_at_every_tick() -> None:
    setup = SimulationSetup(control_rate_hz=500.0, substeps=3)
    grid = setup.reference_grid()
    gait, n = setup.gait, setup.ticks_per_step
    expected = gait.toe_off_phase + np.arange(n) * setup.dt_s / gait.stride_time_s
    np.testing.assert_allclose(grid.tick_phase, expected, rtol=0.0, atol=1e-12)
    assert len(grid.q_rad) == 2 * setup.substeps * n + 1  # every RK4 stage time, h/2 apart
    for k in (0, n // 2, n - 1):
        sample = gait.sample(grid.tick_phase[k])
        np.testing.assert_allclose(grid.references[k].q_rad, sample.q_rad, atol=1e-12)
        np.testing.assert_array_equal(grid.q_rad[2 * setup.substeps * k], grid.references[k].q_rad)
        split = 1 if grid.tick_phase[k] < gait.subphase_split_phase else 2
        assert grid.tick_subphase[k] == grid.references[k].subphase == split


def test_the_live_path_sees_the_simulated_legs_model_and_schedule() -> None:
    setup = SimulationSetup(
        subject=Subject(mass_kg=60.0, height_m=1.70), exoskeleton=Exoskeleton.named("full")
    )
    leg = SimulatedLeg(setup)
    np.testing.assert_array_equal(setup.leg_model().constants, leg.model.constants)
    schedule = SwingSchedule.from_setup(setup)
    assert schedule.ticks_per_step == leg.ticks_per_step
    for ours, theirs in zip(schedule.references, leg.references, strict=True):
        assert ours.phase == theirs.phase and ours.subphase == theirs.subphase
        np.testing.assert_array_equal(ours.q_rad, theirs.q_rad)
