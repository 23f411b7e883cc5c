"""The loop's assistance scale (the link-loss ramp) and its step-record hand-off."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.runtime.commands import SetAssistance
from controller.runtime.loop import RealTimeLoop
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup
from controller.types import StepRecord


@pytest.fixture
def setup() -> SimulationSetup:
    return SimulationSetup(seed=3)


def _loop(setup: SimulationSetup) -> tuple[RealTimeLoop, list[TelemetryFrame], list[StepRecord]]:
    frames: list[TelemetryFrame] = []
    records: list[StepRecord] = []
    loop = RealTimeLoop(
        SimPlant(setup),
        FixedImpedance(40.0, 2.0),
        setup,
        clock=ManualClock(),
        publish=frames.append,
        on_step=records.append,
    )
    return loop, frames, records


def test_assistance_ramps_linearly_to_zero_and_back(setup: SimulationSetup) -> None:
    loop, frames, _ = _loop(setup)
    loop.start()
    loop.run(20)
    knee = 1
    assert frames[-1].robot_stiffness_nm_per_rad[knee] == pytest.approx(40.0)
    reply = loop.handle(SetAssistance(0.0, ramp_s=0.5))  # 100 ticks at 200 Hz
    assert reply.ok, reply.message
    loop.run(100)
    k = np.array([f.robot_stiffness_nm_per_rad[knee] for f in frames[20:120]])
    assert np.all(np.diff(k) < 0), "the stiffness must fall at every tick of the ramp"
    assert np.allclose(np.diff(k), -40.0 / 100, atol=1e-9), "a linear ramp of 0.5 s"
    assert k[-1] == 0.0 and loop.assistance_scale == 0.0
    loop.run(10)
    assert all(f.tau_command_nm[knee] == 0.0 for f in frames[-10:]), "transparent: no torque"
    assert loop.handle(SetAssistance(1.0, ramp_s=0.0)).ok
    loop.run(1)
    assert frames[-1].robot_stiffness_nm_per_rad[knee] == pytest.approx(40.0)
    assert loop.status().assistance_scale == 1.0
    loop.stop()


@pytest.mark.parametrize(
    ("command", "field"),
    [
        (SetAssistance(1.5, 1.0), "assistance.scale"),
        (SetAssistance(0.5, -1.0), "assistance.ramp_s"),
    ],
)
def test_bad_assistance_is_refused_and_changes_nothing(
    setup: SimulationSetup, command: SetAssistance, field: str
) -> None:
    loop, _, _ = _loop(setup)
    reply = loop.handle(command)
    assert not reply.ok and field in reply.message and "allowed range" in reply.message
    assert loop.assistance_scale == 1.0


def test_each_finished_step_is_handed_on(setup: SimulationSetup) -> None:
    loop, _, records = _loop(setup)
    n = loop.phase.ticks_per_step
    loop.run(2 * n)
    loop.stop()
    assert [r.index for r in records] == [0, 1]
    assert records[0].q_rad.shape == (n, 3)


@pytest.mark.parametrize("kind", ["transparent", "fixed", "mpc", "optimal", "oscillator"])
def test_warm_up_runs_every_controller_kind_before_the_plant(kind: str) -> None:
    from controller.runtime.loop_process import LoopConfig, warm_up

    config = LoopConfig(setup=SimulationSetup(seed=1), controller=kind, estimator="augmented")
    assert warm_up(config) > 0.0
