"""The loop in its own (spawned) process: start, command round trips, state channel, stop."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller.runtime.channel import StateChannel, TelemetryReader
from controller.runtime.commands import (
    EStop,
    GetStatus,
    Pause,
    ResetSafety,
    Resume,
    SetControllerParams,
    Start,
)
from controller.runtime.loop_process import LoopConfig, LoopProcess, LoopProcessError, StandbyLoop
from controller.runtime.plant import PlantHealth
from controller.runtime.safety import SafetyEvent
from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame
from controller.system.setup import SimulationSetup


def _frame(tick: int) -> TelemetryFrame:
    z = np.zeros(3)
    return TelemetryFrame(tick * 0.005, 0, tick, 0.7, 1, z, z, z, z + tick, z, z, z, z)


def test_state_channel_readers_lose_old_frames_not_the_loop() -> None:
    channel = StateChannel(frame_capacity=16, event_capacity=4)
    fast, slow = TelemetryReader(channel), TelemetryReader(channel)
    for k in range(10):
        channel.write_frame(_frame(k))
    assert [int(r[2]) for r in fast.read()] == list(range(10))
    for k in range(10, 40):
        channel.write_frame(_frame(k))
    rows = slow.read()  # 40 written, only the newest 15 can be read safely
    assert [int(r[2]) for r in rows] == list(range(25, 40))
    assert slow.dropped == 25
    assert fast.read()[-1][PACKED_COLUMNS.index("tau_command_nm[knee]")] == 39.0
    assert channel.latest_frame().tick == 39
    channel.write_event(SafetyEvent(1.0, 200, "rom_stop", "knee", 76.0, 60.0, "x"))
    (event,) = fast.events()
    assert (event.kind, event.joint, event.value, event.limit) == ("rom_stop", "knee", 76.0, 60.0)


def test_the_plant_health_crosses_the_channel_and_ages() -> None:
    """A simulated plant says nothing (None); a plant with drives publishes its state, the
    heartbeat age (grown by the time since it was written when read) and the bus load."""
    channel = StateChannel(frame_capacity=16)
    assert channel.plant_health() is None
    channel.write_plant(PlantHealth("hip: FAULT, knee: OPERATION ENABLED", 12.0, 16.1))
    time.sleep(0.05)
    read = channel.plant_health()
    assert read is not None
    assert read.drive_state == "hip: FAULT, knee: OPERATION ENABLED"
    assert read.bus_load_pct == pytest.approx(16.1)
    assert read.heartbeat_age_ms is not None and 12.0 + 40.0 < read.heartbeat_age_ms < 2000.0
    channel.write_plant(PlantHealth(None, None, None))
    assert channel.plant_health() == PlantHealth(None, None, None)


def test_the_latest_swing_frame_is_found_behind_a_stance() -> None:
    """In stance (sub-phase 0) the robot is transparent: the live-change policy asks what
    the last swing applied, which lies behind the stance's frames in the ring."""
    z = np.zeros(3)
    channel = StateChannel(frame_capacity=16, event_capacity=4)
    assert channel.latest_swing_frame() is None
    for k in range(12):
        sub = 1 if k < 5 else 0  # five swing ticks, then stance
        k_robot = z + (10.0 + k if sub else 0.0)
        channel.write_frame(TelemetryFrame(k * 0.005, 0, k, 0.7, sub, z, z, z, z, z, z, k_robot, z))
    found = channel.latest_swing_frame()
    assert found is not None and found.tick == 4 and found.robot_stiffness_nm_per_rad[1] == 14.0
    for k in range(12, 40):  # a stance longer than the ring: no swing left to ask
        channel.write_frame(TelemetryFrame(k * 0.005, 0, k, 0.1, 0, z, z, z, z, z, z, z, z))
    assert channel.latest_swing_frame() is None


@pytest.mark.parametrize("plant", ["sim", "can-emulator"])
def test_loop_process_round_trip(plant: str) -> None:
    config = LoopConfig(setup=SimulationSetup(seed=3), plant=plant, frame_capacity=8192)
    with LoopProcess(config) as proc:
        assert proc.alive and proc.status().run_state == "idle"
        reader = proc.reader(from_start=True)
        assert proc.command(Start()).ok
        time.sleep(0.5)
        reply = proc.command(SetControllerParams({"stiffness_nm_per_rad": 70.0}))
        assert reply.ok and reply.status.controller_params == {"stiffness_nm_per_rad": 70.0}
        bad = proc.command(SetControllerParams({"stiffness_nm_per_rad": -1.0}))
        assert not bad.ok and "0-500" in bad.message  # validated in the loop process
        estop = proc.command(EStop())
        assert estop.ok and estop.status.safety_state == "estop"
        time.sleep(0.2)
        frames = reader.frames()
        assert len(frames) > 20 and reader.dropped == 0
        dt = config.setup.dt_s
        ticks = [round(f.t_s / dt) for f in frames]
        assert ticks == list(range(len(frames)))  # every tick, in order
        # The e-stop was handled after tick ``status.tick - 1``: zero from the next tick on.
        after = frames[estop.status.tick :]
        assert after and all(np.all(f.tau_command_nm == 0.0) for f in after)
        assert any(abs(f.tau_command_nm[1]) > 0.1 for f in frames)  # it did assist before
        assert "estop" in [e.kind for e in reader.events()]
        assert proc.command(ResetSafety()).ok
        # re-armed: the e-stop paused the loop; Resume (a ramp from zero) before a pause
        assert proc.command(GetStatus()).status.run_state == "paused"
        assert proc.command(Resume()).ok
        assert proc.command(Pause()).ok
        status = proc.command(GetStatus()).status
        assert status.run_state == "paused" and status.tick > 100
    assert not proc.alive


def test_a_bad_configuration_is_reported_by_the_process() -> None:
    proc = LoopProcess(LoopConfig(controller="magic"))
    with pytest.raises(LoopProcessError, match=r"controller\.kind = 'magic'"):
        proc.start()
    assert not proc.alive


@pytest.mark.parametrize("warm", [True, False])
def test_a_standby_loop_becomes_a_sessions_loop(warm: bool) -> None:
    """Warmed up (or taken up while still warming), it runs its session as a fresh process
    does: frames from tick 0 and its e-stop word acting on the loop."""
    standby = StandbyLoop(step_records=False, estimator=None)
    if warm:
        deadline = time.monotonic() + 120
        while not standby.ready:
            assert time.monotonic() < deadline, "the standby never finished its warm-up"
            time.sleep(0.05)
    config = LoopConfig(setup=SimulationSetup(seed=4), controller="fixed")
    with pytest.raises(LoopProcessError, match="does not fit"):
        LoopProcess(LoopConfig(frame_capacity=8192), standby=standby)
    assert standby.usable
    with LoopProcess(config, standby=standby) as proc:
        assert not standby.usable and proc.safety_block is standby.safety_block
        reader = proc.reader(from_start=True)
        assert proc.command(Start()).ok
        time.sleep(0.4)
        generation = proc.safety_block.set_estop(True)
        deadline = time.monotonic() + 2
        while proc.safety_block.acknowledged_tick(generation) is None:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        acted = proc.safety_block.acknowledged_tick(generation)
        time.sleep(0.1)
        frames = reader.frames()
        assert [round(f.t_s / config.setup.dt_s) for f in frames] == list(range(len(frames)))
        assert any(abs(f.tau_command_nm[1]) > 0.1 for f in frames[:acted])
        assert all(np.all(f.tau_command_nm == 0.0) for f in frames[acted:])
    assert not proc.alive


def test_an_unused_standby_goes_away() -> None:
    standby = StandbyLoop(step_records=False, estimator=None)
    standby.close()
    assert not standby.process.is_alive() and not standby.usable
