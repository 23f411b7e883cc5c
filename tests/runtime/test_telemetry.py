"""Telemetry frames pack and unpack, and a simulated run yields one per tick."""

from __future__ import annotations

import numpy as np

from controller.control.base import FixedImpedance
from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame, frames_from_result
from controller.sim.simulator import Simulator
from controller.system.setup import SimulationSetup


def test_frames_round_trip_and_cover_every_tick() -> None:
    result = Simulator(SimulationSetup(seed=2), FixedImpedance(40.0, 1.0)).run(2)
    frames = list(frames_from_result(result))
    assert len(frames) == result.q_rad.shape[0] * result.q_rad.shape[1]
    packed = np.array([f.pack() for f in frames])
    assert packed.dtype == np.float32 and packed.shape[1] == len(PACKED_COLUMNS)
    back = TelemetryFrame.unpack(packed[37])
    assert back.step == frames[37].step and back.tick == frames[37].tick
    np.testing.assert_allclose(back.q_rad, frames[37].q_rad, rtol=1e-6)
    np.testing.assert_allclose(back.robot_stiffness_nm_per_rad, [0.0, 40.0, 0.0])
    assert np.isnan(back.tau_user_estimate_nm).all()
    assert np.all(np.diff(packed[:, 0]) > 0)  # time runs forward across steps
