"""The e-stop word in shared memory: read every tick before the controller, acknowledged with
the tick it acted from, released into a ramp, and never clearing a session's own trips."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.runtime.commands import ResetSafety, Resume, Start
from controller.runtime.loop import RealTimeLoop
from controller.runtime.loop_process import LoopConfig, LoopProcess
from controller.runtime.safety import SafetyLimits
from controller.runtime.safety_block import SafetyBlock
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup


def _loop(
    setup: SimulationSetup, block: SafetyBlock, safety: SafetyLimits | None = None
) -> tuple[RealTimeLoop, list[TelemetryFrame]]:
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        SimPlant(setup),
        FixedImpedance(60.0, 2.0),
        setup,
        safety=safety,
        clock=ManualClock(),
        publish=frames.append,
        safety_block=block,
        rearm_ramp_s=0.5,
    )
    return loop, frames


@pytest.mark.parametrize("seed", [1, 4])
@pytest.mark.parametrize("at_tick", [7, 40])
def test_estop_word_zeroes_torque_from_the_tick_it_is_read(seed: int, at_tick: int) -> None:
    setup = SimulationSetup(seed=seed)
    block = SafetyBlock()
    loop, frames = _loop(setup, block)
    loop.run(at_tick)
    assert any(abs(f.tau_command_nm[1]) > 0.1 for f in frames)
    generation = block.set_estop(True)
    assert block.acknowledged_tick(generation) is None  # nothing ticked yet
    loop.run(30)
    acted = block.acknowledged_tick(generation)
    assert acted == at_tick
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames[acted:])
    assert loop.safety.state == "estop" and "estop" in [e.kind for e in loop.events]
    loop.stop()


@pytest.mark.parametrize("ramp_s", [0.5, 2.0])
def test_release_leaves_the_session_paused_and_resume_ramps_in_from_zero(ramp_s: float) -> None:
    setup = SimulationSetup(seed=2)
    block = SafetyBlock(estop=True)  # created latched: the session comes up at zero torque
    loop, frames = _loop(setup, block)
    loop.rearm_ramp_s = ramp_s
    loop.run(40)
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames)
    assert loop.run_state.value == "paused"
    refused = loop.handle(Resume())
    assert not refused.ok and "e-stop" in refused.message
    generation = block.set_estop(False)
    loop.run(60)
    released = block.acknowledged_tick(generation)
    assert released == 40
    # released, yet nothing moves until someone presses Resume: re-arm, not restart
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames[released:])
    assert all(np.all(f.robot_stiffness_nm_per_rad == 0.0) for f in frames[released:])
    assert loop.run_state.value == "paused" and loop.status().assistance_scale == 0.0
    reply = loop.handle(Resume())
    assert reply.ok, reply.message
    resumed = len(frames)
    loop.run(int(ramp_s / setup.dt_s) + 200)
    knee = np.array([abs(f.tau_command_nm[1]) for f in frames[resumed:]])
    first_100ms = int(0.1 / setup.dt_s)
    # linear ramp: within the first 100 ms at most 100 ms / ramp of the torque reached later
    assert knee[:first_100ms].max() <= (0.1 / ramp_s) * knee[-200:].max() + 0.05
    assert knee[:first_100ms].max() < 2.0
    assert loop.assistance_scale == 1.0 and loop.safety.state in ("ok", "warning")
    loop.stop()


def test_releasing_the_estop_keeps_a_sessions_own_trip_and_its_reset_keeps_the_estop() -> None:
    setup = SimulationSetup(seed=1)
    block = SafetyBlock()
    # a knee range that normal swing leaves at once: a rom_stop of this session
    limits = SafetyLimits(
        rom_deg={"knee": (0.0, 5.0)}, rom_warn_margin_deg=1.0, rom_stop_margin_deg=2.0
    )
    loop, frames = _loop(setup, block, limits)
    loop.run(60)
    assert any(e.kind == "rom_stop" for e in loop.events)
    block.set_estop(True)
    loop.run(2)
    block.set_estop(False)
    loop.run(2)
    assert loop.safety.stopped and not loop.safety.estop_latched  # the trip stays
    block.set_estop(True)
    loop.run(2)
    reply = loop.handle(ResetSafety())
    assert reply.ok and "e-stop stays latched" in reply.message
    loop.run(5)
    assert loop.safety.estop_latched
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames[-5:])
    loop.stop()


def test_a_loop_process_created_latched_never_gives_torque() -> None:
    block = SafetyBlock(estop=True)
    config = LoopConfig(setup=SimulationSetup(seed=5), plant="sim", frame_capacity=4096)
    with LoopProcess(config, safety_block=block) as proc:
        reader = proc.reader(from_start=True)
        assert proc.command(Start()).ok
        time.sleep(0.4)
        frames = reader.frames()
        assert len(frames) > 20
        assert all(np.all(f.tau_command_nm == 0.0) for f in frames)
        assert block.acknowledged_tick(block.generation) == 0
        generation = block.set_estop(False)
        deadline = time.monotonic() + 2.0
        while block.acknowledged_tick(generation) is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert block.acknowledged_tick(generation) is not None
        time.sleep(0.3)
        assert all(np.all(f.tau_command_nm == 0.0) for f in reader.frames())  # re-armed: paused
        assert proc.command(Resume()).ok
        time.sleep(0.6)
        assert any(abs(f.tau_command_nm[1]) > 0.1 for f in reader.frames())


class _SlowWriter(SafetyBlock):
    """A parent paused between its two stores while the loop ticks ``between`` times."""

    def __init__(self, *, between: int) -> None:
        super().__init__()
        self.between = between
        self.loop: RealTimeLoop | None = None

    def _raise_generation(self) -> int:
        assert self.loop is not None
        self.loop.run(self.between)
        return super()._raise_generation()


@pytest.mark.parametrize("between", [1, 3, 17])
@pytest.mark.parametrize("at_tick", [5, 52])
def test_a_press_latches_even_when_the_loop_reads_between_the_two_stores(
    between: int, at_tick: int
) -> None:
    block = _SlowWriter(between=between)
    loop, frames = _loop(SimulationSetup(seed=3), block)
    block.loop = loop
    loop.run(at_tick)
    assert any(abs(f.tau_command_nm[1]) > 0.1 for f in frames)
    generation = block.set_estop(True)  # the loop runs `between` ticks inside this call
    # the word alone latched it, at the first tick after the first store
    assert loop.safety.estop_latched
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames[at_tick:])
    assert block.acknowledged_tick(generation) is None  # that generation is not read yet
    loop.run(3)
    acted = block.acknowledged_tick(generation)
    assert acted == at_tick + between  # honest: no earlier than the loop saw the generation
    assert block.acknowledged_estop is True
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames[acted:])
    assert [e.kind for e in loop.events].count("estop") == 1  # one episode, not two
    # the state every frame and every poll carry, so the dashboard's badge: a loop that once
    # acknowledged such a press without latching kept saying "ok" for as long as one waited
    loop.run(int(2.0 / loop.dt_s))
    assert loop.status().safety_state == "estop"
    loop.stop()


def test_a_release_read_between_the_two_stores_waits_for_its_generation() -> None:
    block = _SlowWriter(between=4)
    loop, frames = _loop(SimulationSetup(seed=2), block)
    block.loop = loop
    block.between = 0
    block.set_estop(True)
    loop.run(10)
    block.between = 4
    generation = block.set_estop(False)  # the word is 0 for 4 ticks before its generation
    assert loop.safety.estop_latched  # a level of 0 alone never releases
    loop.run(2)
    assert not loop.safety.estop_latched
    assert block.acknowledged_tick(generation) == 14 and block.acknowledged_estop is False
    assert all(np.all(f.tau_command_nm == 0.0) for f in frames)  # released into pause
    loop.stop()
