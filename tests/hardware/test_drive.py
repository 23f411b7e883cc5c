"""The host's CiA 402 drive against the emulated EPOS4/EPOS2 on python-can's virtual bus."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest

from controller.hardware.can_plant import load_object_dictionary
from controller.hardware.cia301 import EMCY_HEARTBEAT
from controller.hardware.cia402 import State402
from controller.hardware.drive import CanDrive
from controller.hardware.emulator import DriveEmulator
from controller.hardware.network import CanNetwork
from controller.hardware.profiles import drive_profile
from controller.hardware.settings import CanSettings
from controller.model.exoskeleton import Exoskeleton
from controller.runtime.plant import PlantFaultError, PlantTimeoutError
from controller.system.setup import SimulationSetup


class Bench:
    """Host network + one drive object, with the emulator on the same virtual channel."""

    def __init__(self, settings: CanSettings, emulate: bool = True) -> None:
        self.settings = settings
        setup = SimulationSetup(exoskeleton=Exoskeleton.named("knee"))
        self.emulator = DriveEmulator(setup, settings).start() if emulate else None
        self.net = CanNetwork.from_settings(settings).connect()
        self.drive = CanDrive(
            self.net,
            "knee",
            settings.node_ids["knee"],
            settings,
            drive_profile(settings.profile),
            load_object_dictionary(settings, settings.node_ids["knee"]),
            60.0,
            threading.Condition(),
        )

    def close(self) -> None:
        self.drive.detach()
        self.net.close()
        if self.emulator is not None:
            self.emulator.close()


@pytest.fixture
def bench(settings: CanSettings) -> Iterator[Bench]:
    b = Bench(settings)
    yield b
    b.close()


def test_bring_up_reaches_operation_enabled_in_cyclic_synchronous_torque(bench: Bench) -> None:
    info = bench.drive.bring_up()
    assert info.device_name == "EPOS4"
    assert "CYCLIC SYNCHRONOUS TORQUE" in info.modes
    # 0x6076 of the emulated motor is 512871 µN m (a maxon EC motor: 4760 mA x 107746 µN m/A).
    assert info.rated_torque_nm == pytest.approx(0.512871)
    assert bench.drive.statusword() is State402.OPERATION_ENABLED
    emulated = bench.emulator.drive()
    s = bench.settings
    # What the host configured over SDO is in the drive's object dictionary.
    assert emulated.get(0x6060) == 10 and emulated.get(0x6061) == 10
    assert emulated.get(0x6007) == 2  # a dead host disables voltage
    assert emulated.get(0x1017) == s.drive_heartbeat_ms
    assert emulated.get(0x1016, 1) == (s.host_node_id << 16) | s.host_heartbeat_timeout_ms
    assert emulated.get(0x1A00, 0) == 3 and emulated.get(0x1A00, 3) == 0x60640020
    assert emulated.get(0x1800, 2) == 1  # TxPDO1 on every SYNC
    assert emulated.node.nmt.state == "OPERATIONAL"
    # Back down: disabled, pre-operational, the host no longer supervised.
    assert bench.drive.shutdown() == []
    assert bench.drive.statusword() is State402.SWITCH_ON_DISABLED
    assert emulated.get(0x1016, 1) == 0
    assert emulated.node.nmt.state == "PRE-OPERATIONAL"


def test_epos2_profile_uses_current_mode(settings: CanSettings) -> None:
    b = Bench(settings.replace(profile="epos2", torque_constant_nm_per_a=0.05))
    try:
        info = b.drive.bring_up()
        assert info.device_name == "EPOS2"
        assert b.emulator.drive().get(0x6061) == -3
        # Rated torque = continuous current 0x6410:01 (4760 mA) x k_t.
        assert info.rated_torque_nm == pytest.approx(4.760 * 0.05)
        assert b.emulator.drive().get(0x1600, 2) == 0x20300010  # 0x2030 current setpoint
    finally:
        b.close()


def test_fault_reset_then_a_persistent_fault(bench: Bench) -> None:
    bench.drive.bring_up()
    bench.emulator.raise_fault(0x3210)
    deadline = time.monotonic() + 2.0
    while not bench.drive.emcy_log and time.monotonic() < deadline:
        time.sleep(0.005)
    assert bench.drive.emcy_log[-1].code == 0x3210
    assert bench.drive.statusword() is State402.FAULT
    bench.drive.fault_reset()  # 0x00, 0x80 (rising edge), then shutdown, switch on, enable
    assert bench.drive.statusword() is State402.OPERATION_ENABLED
    assert bench.emulator.drive().get(0x603F) == 0
    bench.emulator.raise_fault(0x2310, persistent=True)
    with pytest.raises(PlantFaultError, match="stays in FAULT"):
        bench.drive.fault_reset()


def test_a_dead_host_makes_the_drive_disable(bench: Bench) -> None:
    bench.drive.bring_up()
    host = bench.settings.host_node_id
    for _ in range(3):  # the drive supervises the host from its first heartbeat on
        bench.net.send(0x700 + host, b"\x05")
        time.sleep(0.01)
    timeout_s = bench.settings.host_heartbeat_timeout_ms / 1000.0
    deadline = time.monotonic() + 5 * timeout_s
    while bench.emulator.drive().abort_events == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert bench.emulator.drive().abort_events == 1
    assert bench.drive.statusword() is State402.SWITCH_ON_DISABLED  # 0x6007 = 2
    assert any(e.code == EMCY_HEARTBEAT for e in bench.drive.emcy_log)


def test_an_unsupported_mode_is_refused_over_sdo(bench: Bench) -> None:
    bench.drive.reset_and_wait_bootup()
    with pytest.raises(PlantFaultError, match="refused writing 4 to 0x6060"):
        bench.drive.sdo_write(
            0x6060, 0, 4
        )  # profile torque: not on an EPOS4 (its DCF reports 0x3A5)


def test_nmt_reset_restores_defaults_and_sends_boot_up(bench: Bench) -> None:
    bench.drive.bring_up()
    bench.drive.reset_and_wait_bootup()  # raises if no boot-up comes
    emulated = bench.emulator.drive()
    assert emulated.get(0x6007) == 3  # EDS default again
    assert emulated.node.nmt.state == "PRE-OPERATIONAL"
    assert emulated.state is State402.SWITCH_ON_DISABLED


def test_no_drive_on_the_bus_is_a_boot_timeout(settings: CanSettings) -> None:
    b = Bench(settings.replace(boot_timeout_s=0.1), emulate=False)
    try:
        with pytest.raises(PlantTimeoutError, match="no boot-up"):
            b.drive.bring_up()
    finally:
        b.close()


def test_an_injected_bus_stays_open_for_its_owner(settings: CanSettings) -> None:
    bus = can.Bus(interface="virtual", channel=settings.channel)
    try:
        net = CanNetwork.from_settings(settings, bus).connect()
        net.close()
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert isinstance(net.network, canopen.Network)
    finally:
        bus.shutdown()
