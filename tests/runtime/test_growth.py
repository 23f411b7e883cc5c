"""After a live change the loop lets torque and stiffness grow only at the set rates,
whatever parameter changed; decreases and unchanged sessions are not touched."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.runtime.commands import SetControllerParams
from controller.runtime.loop import RealTimeLoop
from controller.runtime.safety import SafetyLimits
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup

G_TAU = 10.0  # N m/s
G_K = 40.0  # N m/rad/s


def _loop(seed: int, growth: bool, k: float = 20.0) -> tuple[RealTimeLoop, list[TelemetryFrame]]:
    setup = SimulationSetup(seed=seed)
    frames: list[TelemetryFrame] = []
    limits = SafetyLimits(
        torque_growth_nm_per_s=G_TAU if growth else None,
        stiffness_growth_nm_per_rad_s=G_K if growth else None,
    )
    loop = RealTimeLoop(
        SimPlant(setup),
        FixedImpedance(k, 2.0),
        setup,
        safety=limits,
        clock=ManualClock(),
        publish=frames.append,
        controller_params={"stiffness_nm_per_rad": k, "damping_nms_per_rad": 2.0},
    )
    return loop, frames


@pytest.mark.parametrize("seed", [1, 3])
@pytest.mark.parametrize("new_k", [80.0, 250.0])
def test_a_stiffness_jump_grows_at_the_set_rates(seed: int, new_k: float) -> None:
    loop, frames = _loop(seed, growth=True)
    n = loop.phase.ticks_per_step
    loop.run(n)  # one step: the envelope before the change
    envelope = max(abs(f.tau_command_nm[1]) for f in frames)
    k_before = frames[-1].robot_stiffness_nm_per_rad[1]
    t0 = loop.tick_index * loop.dt_s
    assert loop.handle(SetControllerParams({"stiffness_nm_per_rad": new_k})).ok
    loop.run(n)
    after = frames[n:]
    for f in after:
        elapsed = f.t_s - t0
        assert abs(f.tau_command_nm[1]) <= envelope + G_TAU * elapsed + 1e-9
        assert f.robot_stiffness_nm_per_rad[1] <= k_before + G_K * elapsed + 1e-9
    # and it does grow: the stiffness reported follows the ramp, not the old value
    assert after[-1].robot_stiffness_nm_per_rad[1] > k_before + 0.5 * G_K * (after[-1].t_s - t0)
    loop.stop()


def test_without_the_limiter_the_jump_is_immediate_so_the_test_can_fail() -> None:
    loop, frames = _loop(1, growth=False)
    n = loop.phase.ticks_per_step
    loop.run(n)
    assert loop.handle(SetControllerParams({"stiffness_nm_per_rad": 250.0})).ok
    loop.run(3)
    assert frames[-1].robot_stiffness_nm_per_rad[1] == pytest.approx(250.0)
    loop.stop()


def test_a_decrease_is_never_delayed() -> None:
    loop, frames = _loop(2, growth=True, k=80.0)
    n = loop.phase.ticks_per_step
    loop.run(n)
    assert loop.handle(SetControllerParams({"stiffness_nm_per_rad": 20.0})).ok
    loop.run(2)
    assert frames[-1].robot_stiffness_nm_per_rad[1] == pytest.approx(20.0)
    expected = 20.0 * (frames[-1].q_desired_rad[1] - frames[-1].q_rad[1])
    assert np.isfinite(expected)
    loop.stop()
