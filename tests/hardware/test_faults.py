"""Every injected fault ends in zero torque within a stated number of ticks, with an event.

The loop runs on an injected :class:`ManualClock` (no sleeping); the CAN traffic to the
emulated drive is real. "Zero torque" is checked twice: the command the loop wrote, and the
torque the emulated drive applied to its leg (``applied_torque_nm[k]`` is what the drive held
after the loop's tick ``k``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.hardware.cia402 import State402
from controller.hardware.emulator import DriveEmulator
from controller.hardware.settings import CanSettings
from controller.runtime.commands import EStop, ResetSafety, Resume
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import Plant, make_plant
from controller.runtime.safety import SafetyEvent, SafetyLimits
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup
from tests.can_fixtures import ExpectedThreadErrors

KNEE = 1
STALE_TICKS = 3


class Rig:
    """The loop on a CAN plant (or a SimPlant) with the emulator, recording everything."""

    def __init__(
        self,
        setup: SimulationSetup,
        settings: CanSettings | None,
        safety: SafetyLimits | None = None,
        stiffness: float = 60.0,
    ) -> None:
        self.emulator = DriveEmulator(setup, settings).start() if settings else None
        self.plant: Plant = (
            make_plant("can", setup, settings=settings, encoders=self.emulator.encoders)
            if self.emulator is not None
            else SimPlant(setup)
        )
        self.frames: list[TelemetryFrame] = []
        self.events: list[SafetyEvent] = []
        limits = safety or SafetyLimits(stale_ticks=STALE_TICKS)
        self.loop = RealTimeLoop(
            self.plant,
            FixedImpedance(stiffness, 2.0),
            setup,
            safety=limits,
            clock=ManualClock(),
            publish=self.frames.append,
            on_event=self.events.append,
        )
        self.loop.start()

    def run(self, ticks: int) -> None:
        self.loop.run(ticks)

    def run_until_stop(self, max_ticks: int) -> SafetyEvent:
        for _ in range(max_ticks):
            self.loop.run(1)
            stops = [e for e in self.events if e.stops]
            if stops:
                return stops[0]
        raise AssertionError(f"no stop within {max_ticks} ticks; events: {self.events}")

    def command(self, tick: int) -> float:
        return float(self.frames[tick].tau_command_nm[KNEE])

    def applied(self, tick: int) -> float:
        """The knee torque the drive held after tick ``tick`` (known at the next SYNC)."""
        assert self.emulator is not None
        if len(self.emulator.applied_torque_nm) <= tick:
            self.run(tick + 1 - len(self.emulator.applied_torque_nm))
        return float(self.emulator.applied_torque_nm[tick][KNEE])

    def close(self) -> None:
        self.loop.stop()
        if self.emulator is not None:
            self.emulator.close()


@pytest.fixture
def rig(setup: SimulationSetup, settings: CanSettings) -> Iterator[Rig]:
    r = Rig(setup, settings)
    yield r
    r.close()


def _assisting(rig: Rig) -> int:
    """Run until the robot pushes; the tick index reached."""
    rig.run(30)
    assert abs(rig.command(29)) > 0.5
    return rig.loop.tick_index


def _still_ticking(rig: Rig, ticks: int = 10) -> None:
    """After a stop the loop goes on publishing, at zero torque, in the stopped state."""
    n = len(rig.frames)
    rig.run(ticks)
    assert len(rig.frames) == n + ticks
    assert all(f.tau_command_nm[KNEE] == 0.0 for f in rig.frames[n:])
    assert rig.loop.safety.stopped


def test_dropped_txpdos_stop_after_the_tolerated_ticks(rig: Rig) -> None:
    injected = _assisting(rig)
    rig.emulator.drop_tpdos(None)
    event = rig.run_until_stop(STALE_TICKS + 2)
    assert event.kind == "stale_measurement"
    # Tolerated ticks hold the last command; the next one is zero at the loop and at the drive.
    assert event.tick == injected + STALE_TICKS
    assert rig.command(event.tick) == 0.0 and rig.applied(event.tick) == 0.0
    _still_ticking(rig, 3)  # each of these waits the TxPDO timeout: keep it short
    # The drive comes back: a reset resumes assistance.
    rig.emulator.clear_faults()
    rig.run(1)
    assert rig.loop.handle(ResetSafety()).ok
    assert rig.loop.handle(Resume()).ok  # a stop pauses: assistance comes back through the ramp
    rig.run(60)
    assert abs(rig.command(rig.loop.tick_index - 1)) > 0.1


def test_emcy_stops_at_the_next_tick(rig: Rig) -> None:
    injected = _assisting(rig)
    rig.emulator.send_emcy(0x4210)
    event = rig.run_until_stop(2)
    assert event.kind == "drive_fault" and "0x4210" in event.message
    assert event.tick == injected  # zero torque in the very next tick
    assert rig.command(event.tick) == 0.0 and rig.applied(event.tick) == 0.0
    _still_ticking(rig)


def test_drive_fault_stops_and_fault_reset_recovers(rig: Rig) -> None:
    injected = _assisting(rig)
    rig.emulator.raise_fault(0x3210)
    event = rig.run_until_stop(2)
    assert event.kind == "drive_fault" and event.tick == injected
    assert rig.command(event.tick) == 0.0
    # The drive itself went to FAULT: its torque is off whatever the host sends.
    assert rig.emulator.drive().state is State402.FAULT
    _still_ticking(rig)
    reply = rig.loop.handle(ResetSafety())  # CiA 402 fault reset, re-enable, clear the trip
    assert reply.ok, reply.message
    assert rig.emulator.drive().state is State402.OPERATION_ENABLED
    assert rig.loop.handle(Resume()).ok  # a stop pauses: assistance comes back through the ramp
    rig.run(60)
    assert abs(rig.command(rig.loop.tick_index - 1)) > 0.1
    assert rig.loop.safety.state in ("ok", "warning")


def test_lost_drive_heartbeat_stops(setup: SimulationSetup, settings: CanSettings) -> None:
    rig = Rig(setup, settings.replace(drive_heartbeat_ms=10, drive_heartbeat_timeout_ms=60))
    try:
        injected = _assisting(rig)
        rig.emulator.stop_heartbeat()
        started = time.monotonic()
        # Detection takes the heartbeat timeout in real time (60 ms); the ticks meanwhile are
        # as fast as the bus allows, so bound the wait generously in ticks.
        event = rig.run_until_stop(5000)
        assert event.kind == "connection_lost" and "heartbeat lost" in event.message
        assert time.monotonic() - started >= 0.060 - 0.010  # not before the timeout
        assert event.tick > injected
        assert rig.command(event.tick) == 0.0 and rig.applied(event.tick) == 0.0
        _still_ticking(rig)
    finally:
        rig.close()


def test_a_bus_error_stops_and_the_drive_disables_itself(
    setup: SimulationSetup, settings: CanSettings, thread_errors: ExpectedThreadErrors
) -> None:
    # The host's receive thread dies with the bus (python-can re-raises in its notifier);
    # everything else must go on.
    thread_errors.allow(can.CanOperationError, "Notifier")
    rig = Rig(setup, settings.replace(host_heartbeat_timeout_ms=100))
    try:
        _assisting(rig)
        rig.plant.net.bus.shutdown()  # the host's adapter is gone
        event = rig.run_until_stop(2)
        assert event.kind == "connection_lost"
        assert rig.command(event.tick) == 0.0
        _still_ticking(rig)
        # Nothing reaches the drive any more: its heartbeat consumer (0x1016) and abort
        # option (0x6007 = 2) take the torque off within the host heartbeat timeout.
        drive = rig.emulator.drive()
        deadline = time.monotonic() + 2.0
        while drive.abort_events == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert drive.abort_events == 1
        assert drive.state is State402.SWITCH_ON_DISABLED
        assert drive.torque_command_nm() == 0.0
    finally:
        rig.close()


def test_the_drive_going_bus_off_stops(setup: SimulationSetup, settings: CanSettings) -> None:
    rig = Rig(setup, settings.replace(tpdo_timeout_s=0.02))
    try:
        injected = _assisting(rig)
        rig.emulator.bus_off()
        event = rig.run_until_stop(STALE_TICKS + 2)
        assert event.kind in ("stale_measurement", "connection_lost")
        assert event.tick <= injected + STALE_TICKS
        assert rig.command(event.tick) == 0.0
        _still_ticking(rig, 3)
    finally:
        rig.close()


def test_a_non_finite_encoder_value_stops_in_the_same_tick(rig: Rig) -> None:
    injected = _assisting(rig)
    rig.emulator.encoders["ankle"].inject_nan()
    event = rig.run_until_stop(1)
    assert event.kind == "non_finite" and event.joint == "ankle"
    assert event.tick == injected and rig.command(event.tick) == 0.0
    assert rig.applied(event.tick) == 0.0
    _still_ticking(rig)


def test_rom_exceeded_warns_fades_and_stops(setup: SimulationSetup) -> None:
    # A narrow knee range (10-45 deg): the swing reference peaks at about 66 deg, so a stiff
    # controller drives the knee through the warning (45), the fade (50-60) and the stop (60).
    limits = SafetyLimits(
        rom_deg={"knee": (10.0, 45.0), "hip": (-40, 60), "ankle": (-40, 40)},
        rom_warn_margin_deg=5.0,
        rom_stop_margin_deg=15.0,
    )
    rig = Rig(setup, None, safety=limits, stiffness=150.0)
    try:
        event = rig.run_until_stop(200)
        assert event.kind == "rom_stop" and event.joint == "knee" and event.value >= 60.0
        kinds = [e.kind for e in rig.events if e.joint == "knee"]
        assert kinds.index("rom_warning") < kinds.index("rom_fade") < kinds.index("rom_stop")
        assert rig.command(event.tick) == 0.0  # the tick that saw the limit sends zero
        fading = [f for f in rig.frames if f.tick > 0][: event.tick]
        assert any(abs(f.tau_command_nm[KNEE]) > 0.0 for f in fading)
        _still_ticking(rig)
    finally:
        rig.close()


def test_estop_zeroes_within_one_tick_and_latches(rig: Rig) -> None:
    _assisting(rig)
    reply = rig.loop.handle(EStop())
    assert reply.ok and reply.status.safety_state == "estop"
    tick = rig.loop.tick_index
    rig.run(1)
    assert rig.command(tick) == 0.0 and rig.applied(tick) == 0.0
    assert [e.kind for e in rig.events][-1] == "estop"
    rig.run(40)  # latched: nothing brings the torque back by itself
    assert all(f.tau_command_nm[KNEE] == 0.0 for f in rig.frames[tick:])
    assert all(a[KNEE] == 0.0 for a in list(rig.emulator.applied_torque_nm)[tick:])
    assert rig.loop.handle(ResetSafety()).ok
    assert rig.loop.handle(Resume()).ok  # the e-stop paused: assistance comes back through the ramp
    rig.run(60)
    assert abs(rig.command(rig.loop.tick_index - 1)) > 0.1
    assert np.isfinite([f.q_rad for f in rig.frames]).all()


def test_delayed_txpdos_within_the_timeout_are_not_a_fault(rig: Rig) -> None:
    _assisting(rig)
    rig.emulator.delay_tpdos(0.3 * rig.plant.settings.tpdo_timeout_s)  # a loaded drive
    n = len(rig.frames)
    rig.run(10)
    assert not rig.loop.safety.stopped and not [e for e in rig.events if e.stops]
    assert all(np.isfinite(f.q_rad).all() for f in rig.frames[n:])  # every tick measured
    assert abs(rig.command(rig.loop.tick_index - 1)) > 0.1
