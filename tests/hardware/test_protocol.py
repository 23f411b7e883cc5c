"""CiA 402 state machine, PDO mapping scripts, unit conversion and bus-load arithmetic."""

from __future__ import annotations

import math

import canopen
import pytest

from controller.errors import ConfigError
from controller.hardware.busload import frame_bits, load_table, tick_traffic
from controller.hardware.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    STATUSWORD,
    State402,
    apply_controlword,
    controlword_towards_enabled,
    decode_statusword,
)
from controller.hardware.drive import TX2_ENTRIES, rx_entries, tx1_entries
from controller.hardware.pdo import PdoCodec, PdoEntry, configure_pdo, read_layout
from controller.hardware.profiles import EPOS2, EPOS4, decode_supported_modes
from controller.hardware.settings import CanSettings, Transmission


def test_every_statusword_decodes_to_its_state() -> None:
    for state, word in STATUSWORD.items():
        assert decode_statusword(word) is state
        # Bits outside the masks (warning 7, target reached 10, ...) do not change the state.
        assert decode_statusword(word | 0x0480) is state


def test_host_path_brings_the_drive_from_every_state_to_operation_enabled() -> None:
    # Two halves of one protocol must agree: the host's choice of controlword, applied by
    # the drive's transition table, reaches operation enabled in at most four commands.
    for start in (
        State402.SWITCH_ON_DISABLED,
        State402.READY_TO_SWITCH_ON,
        State402.SWITCHED_ON,
        State402.QUICK_STOP_ACTIVE,
        State402.FAULT,
    ):
        state, previous, path = start, 0, []
        for _ in range(6):
            cw = controlword_towards_enabled(state)
            if cw is None:
                break
            if cw == CW_FAULT_RESET:  # the host sends 0x00 first for the rising edge
                state = apply_controlword(state, CW_DISABLE_VOLTAGE, previous)
                previous = CW_DISABLE_VOLTAGE
            state = apply_controlword(state, cw, previous)
            previous = cw
            path.append(state)
        assert state is State402.OPERATION_ENABLED, (start, path)
        assert len(path) <= 4


def test_transitions_of_cia402() -> None:
    oe = State402.OPERATION_ENABLED
    assert apply_controlword(oe, CW_QUICK_STOP, CW_ENABLE_OPERATION) is State402.QUICK_STOP_ACTIVE
    assert apply_controlword(oe, CW_DISABLE_VOLTAGE, 0) is State402.SWITCH_ON_DISABLED
    assert apply_controlword(oe, CW_SHUTDOWN, 0) is State402.READY_TO_SWITCH_ON
    assert apply_controlword(oe, CW_SWITCH_ON, 0) is State402.SWITCHED_ON
    # Enable operation does nothing from switch on disabled (no skipping shutdown).
    sod = State402.SWITCH_ON_DISABLED
    assert apply_controlword(sod, CW_ENABLE_OPERATION, 0) is sod
    # Fault reset needs a rising edge of bit 7.
    fault = State402.FAULT
    assert apply_controlword(fault, CW_FAULT_RESET, CW_FAULT_RESET) is fault
    assert apply_controlword(fault, CW_FAULT_RESET, 0) is sod


def test_pdo_configuration_is_the_cia301_sequence() -> None:
    writes: list[tuple[int, int, int]] = []
    configure_pdo(
        lambda i, s, v: writes.append((i, s, v)), 0x1400, 0x1600, 0x201, rx_entries(EPOS4)
    )
    assert writes == [
        (0x1400, 1, 0x80000201),  # disable (bit 31) while mapping
        (0x1400, 2, 1),  # synchronous
        (0x1600, 0, 0),
        (0x1600, 1, 0x60400010),  # controlword, 16 bits
        (0x1600, 2, 0x60710010),  # target torque, 16 bits
        (0x1600, 0, 2),
        (0x1400, 1, 0x201),  # enable
    ]
    # Reading the same objects back gives the layout the emulator uses at NMT start.
    store = {(i, s): v for i, s, v in writes}
    layout = read_layout(lambda i, s: store[(i, s)], 0x1400, 0x1600)
    assert layout.enabled and layout.cob_id == 0x201 and layout.transmission_type == 1
    assert layout.entries == rx_entries(EPOS4)


def test_pdo_payloads_are_byte_exact() -> None:
    od = canopen.import_od(str(EPOS4.eds_path()), 1)
    tx1 = PdoCodec(tx1_entries(EPOS4), od)
    tx2 = PdoCodec(TX2_ENTRIES, od)
    rx = PdoCodec(rx_entries(EPOS4), od)
    assert (tx1.size, tx2.size, rx.size) == (8, 5, 4)
    # statusword 0x0637, torque -5 per mille, position -123456 increments (little endian)
    data = tx1.pack(0x0637, -5, -123456)
    assert data == bytes.fromhex("3706fbffc01dfeff")
    assert tx1.unpack(data) == (0x0637, -5, -123456)
    assert rx.pack(0x000F, 1000) == bytes.fromhex("0f00e803")
    with pytest.raises(ValueError, match="cannot be mapped as 8 bits"):
        PdoCodec((PdoEntry(0x6041, 0, 8),), od)


def test_both_project_eds_files_load_with_the_objects_used() -> None:
    for profile in (EPOS4, EPOS2):
        od = canopen.import_od(str(profile.eds_path()), 5)
        for index in (
            0x1016,
            0x1017,
            0x1400,
            0x1600,
            0x1800,
            0x1A00,
            0x6007,
            0x6040,
            0x6041,
            0x6060,
            0x6061,
            0x6064,
            0x606C,
            0x6502,
            profile.target_index,
            profile.actual_index,
        ):
            assert index in od, (profile.name, hex(index))
        assert od[0x1800][1].default == 0x185  # $NODEID resolved
    assert "CYCLIC SYNCHRONOUS TORQUE" in decode_supported_modes(0x3A5)
    assert "PROFILED TORQUE" not in decode_supported_modes(
        0x3A5
    )  # a maxon EPOS4 DCF reports 0x3A5 (docs/architecture.md)


def test_transmission_converts_motor_units_to_the_joint() -> None:
    t = Transmission(gear_ratio=100.0, increments_per_motor_rev=4096, direction=-1, offset_rad=0.2)
    assert t.position_to_rad(0) == pytest.approx(0.2)
    # One joint revolution is 409600 increments.
    assert t.position_to_rad(-409600) == pytest.approx(0.2 + 2 * math.pi)
    assert t.rad_to_position(t.position_to_rad(12345)) == 12345
    assert t.rpm_to_rad_s(-6000) == pytest.approx(2 * math.pi)  # 6000 rpm motor = 1 rev/s joint
    assert t.motor_to_joint_nm(0.5) == pytest.approx(-50.0)
    assert t.joint_to_motor_nm(t.motor_to_joint_nm(0.37)) == pytest.approx(0.37)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"bitrate": 250_000}, "can.bitrate"),
        ({"profile": "epos3"}, "can.profile"),
        ({"node_ids": {"knee": 1, "hip": 1}}, "can.node_ids"),
        ({"node_ids": {"elbow": 4}}, "can.node_ids.elbow"),
        ({"host_node_id": 1}, "can.host_node_id"),
        ({"abort_connection_option": 7}, "can.abort_connection_option"),
        ({"drive_heartbeat_timeout_ms": 10}, "can.drive_heartbeat_timeout_ms"),
        ({"colour": "red"}, "can.colour"),
    ],
)
def test_bad_settings_name_the_field(change: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        CanSettings().replace(**change)


def test_bus_load_per_tick_with_worst_case_stuffing() -> None:
    # Frame bits by the CAN 2.0A formula; worst case 55, 95, 105, 135 bits for 0, 4, 5, 8 B.
    assert [frame_bits(n) for n in (0, 4, 5, 8)] == [55, 95, 105, 135]
    assert [frame_bits(n, worst_case=False) for n in (0, 8)] == [47, 111]
    one = tick_traffic(1)
    assert [n for _, n in one.frames] == [0, 4, 8, 5]  # SYNC, RxPDO1, TxPDO1, TxPDO2
    loads = {(r["bitrate"], r["rate_hz"]): r["load_pct"] for r in load_table()}
    assert loads[(500_000, 200.0)] == pytest.approx(15.6)  # docs/architecture.md: 15.6 %
    assert loads[(500_000, 1000.0)] == pytest.approx(78.0)
    assert loads[(1_000_000, 1000.0)] == pytest.approx(39.0)
    assert tick_traffic(3).bits == 55 + 3 * (95 + 135 + 105)


def test_a_send_to_a_reader_that_stopped_reading_fails_in_bounded_time() -> None:
    # The loop's bus must never block on a full queue (it has deadlines, and a stop to send):
    # a hub that never reads fills the client's socket, and the send then fails within
    # SEND_TIMEOUT_S instead of waiting for the reader.
    import time
    import uuid

    from can import CanOperationError, Message

    from controller.hardware.unixcan import SEND_TIMEOUT_S, UnixCanBus

    channel = f"full-{uuid.uuid4().hex[:8]}"
    host = UnixCanBus(channel=channel, hub=True)  # hosts the channel, and never polls it
    client = UnixCanBus(channel=channel)
    try:
        frame = Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        started = time.monotonic()
        with pytest.raises(CanOperationError, match="transmit queue full"):
            for _ in range(100_000):
                client.send(frame)
        slowest = time.monotonic() - started
        assert slowest < 30.0  # a gross-stall bound: it did not wait for the reader
        failed = time.monotonic()
        with pytest.raises(CanOperationError):
            client.send(frame)
        assert time.monotonic() - failed < SEND_TIMEOUT_S + 5.0
    finally:
        client.shutdown()
        host.shutdown()
