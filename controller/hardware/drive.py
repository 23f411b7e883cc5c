"""The host side of one CANopen/CiA 402 drive: bring-up, cyclic torque, supervision, stop.

Bring-up (:meth:`CanDrive.bring_up`), in the order a maxon EPOS4 expects it:

1. NMT *reset node*, then wait for the boot-up message (heartbeat with state 0);
2. in pre-operational, over SDO: check the device type is CiA 402, read the device name,
   the supported modes (0x6502) and the torque unit (EPOS4: rated torque 0x6076 in µN m;
   EPOS2: continuous current 0x6410:01 and the torque constant from the settings);
   write the abort-connection option (0x6007), the producer heartbeat (0x1017), the
   consumer heartbeat on the host (0x1016:1 = host id << 16 | timeout ms), the mode
   (0x6060), the torque limit (0x6072) and a zero setpoint;
3. map the PDOs for SYNC-triggered cyclic torque (transmission type 1):
   RxPDO1 0x200+n = controlword + target torque; TxPDO1 0x180+n = statusword + torque
   actual + position actual; TxPDO2 0x280+n = velocity actual + modes display;
4. NMT *start*, and wait for a heartbeat reporting OPERATIONAL;
5. the CiA 402 state machine over SDO (shutdown, switch on, enable operation; fault reset
   first when the drive is in FAULT), and the mode read back from 0x6061 (``canopen``'s
   own ``op_mode`` setter only logs a refusal).

Per tick the plant sends the RxPDO (:meth:`CanDrive.send_torque`), then the SYNC; the
drive's TxPDOs come back through the notifier thread into :meth:`_on_tpdo1` /
:meth:`_on_tpdo2`. Reception uses a flag cleared *before* the SYNC goes out, so a TxPDO
cannot slip between SYNC and wait (the race of ``PdoMap.wait_for_reception``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError, SdoArray, SdoCommunicationError, SdoRecord

from controller.errors import ConfigError
from controller.hardware.cia301 import (
    NMT_PRE_OPERATIONAL,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STATE_NAMES,
    NMT_STATE_OPERATIONAL,
)
from controller.hardware.cia402 import (
    CIA402_DEVICE_PROFILE,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    State402,
    controlword_towards_enabled,
    decode_statusword,
)
from controller.hardware.network import CanNetwork
from controller.hardware.pdo import (
    RPDO_COM,
    RPDO_MAP,
    TPDO_COM,
    TPDO_MAP,
    PdoCodec,
    PdoEntry,
    configure_pdo,
)
from controller.hardware.profiles import EPOS4, DriveProfile, decode_supported_modes
from controller.hardware.settings import CanSettings, Transmission
from controller.runtime.plant import PlantConnectionError, PlantFaultError, PlantTimeoutError

LOG = logging.getLogger(__name__)

_EMCY = struct.Struct("<HB5s")
_STATE_STEP_TIMEOUT_S = 0.5


def rx_entries(profile: DriveProfile) -> tuple[PdoEntry, ...]:
    """RxPDO1: controlword + torque (EPOS4 0x6071 ‰) or current (EPOS2 0x2030 mA)."""
    return (PdoEntry(0x6040, 0, 16), PdoEntry(profile.target_index, 0, 16))


def tx1_entries(profile: DriveProfile) -> tuple[PdoEntry, ...]:
    """TxPDO1: statusword + torque/current actual + position actual (8 bytes)."""
    return (PdoEntry(0x6041, 0, 16), PdoEntry(profile.actual_index, 0, 16), PdoEntry(0x6064, 0, 32))


TX2_ENTRIES = (PdoEntry(0x606C, 0, 32), PdoEntry(0x6061, 0, 8))
"""TxPDO2: velocity actual (rpm) + modes of operation display (5 bytes)."""


@dataclass(frozen=True, slots=True)
class DriveInfo:
    """What bring-up found on the drive (the answer of ``exotutor can-check``).

    Attributes:
        node_id: CANopen node id.
        device_name: 0x1008.
        profile: ``epos4`` or ``epos2``.
        modes: names of the modes in 0x6502.
        rated_torque_nm: motor rated torque, N m (EPOS4 0x6076; EPOS2 continuous current
            x torque constant).
        torque_per_count_nm: motor torque of one setpoint unit, N m (1 ‰ or 1 mA).
    """

    node_id: int
    device_name: str
    profile: str
    modes: tuple[str, ...]
    rated_torque_nm: float
    torque_per_count_nm: float


@dataclass(frozen=True, slots=True)
class DriveSample:
    """One SYNC's TxPDOs from a drive, decoded to joint units (model convention)."""

    state: State402
    q_rad: float
    qd_rad_s: float
    tau_nm: float
    mode: int


class CanDrive:
    """One drive of one joint, on a shared :class:`CanNetwork`.

    Args:
        net: the network (shared by every drive and the host's SYNC and heartbeat).
        joint: ``hip``, ``knee`` or ``ankle``.
        node_id: CANopen node id.
        settings: bus and liveness settings.
        profile: EPOS4 or EPOS2 objects and units.
        od: the object dictionary (our minimal EDS, or the user's maxon EDS/DCF).
        torque_limit_nm: joint torque limit; also written to the drive (0x6072 on EPOS4).
        received: condition notified when both TxPDOs of a SYNC have arrived.
        clock: monotonic clock for heartbeat supervision, s (real time: the drive's
            heartbeats come in real time).
    """

    def __init__(
        self,
        net: CanNetwork,
        joint: str,
        node_id: int,
        settings: CanSettings,
        profile: DriveProfile,
        od: ObjectDictionary,
        torque_limit_nm: float,
        received: threading.Condition,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.net = net
        self.joint = joint
        self.node_id = node_id
        self.settings = settings
        self.profile = profile
        self.transmission: Transmission = settings.transmissions[joint]
        self.torque_limit_nm = torque_limit_nm
        self._clock = clock
        self._received = received
        self.node = canopen.RemoteNode(node_id, od)
        self.node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
        net.network.add_node(self.node)
        self._rx = PdoCodec(rx_entries(profile), od)
        self._tx1 = PdoCodec(tx1_entries(profile), od)
        self._tx2 = PdoCodec(TX2_ENTRIES, od)
        self.info: DriveInfo | None = None
        self._torque_unit_nm = 1.0
        self._target_limit = profile.target_limit
        # Reception state (written by the notifier thread under ``received``).
        self.got = 0  # bit 0: TxPDO1, bit 1: TxPDO2
        self._statusword = 0
        self._torque_raw = 0
        self._position = 0
        self._velocity = 0
        self._mode = 0
        # Liveness and faults.
        self._heartbeat_t: float | None = None
        self._nmt_state: int | None = None
        self._state_seen = threading.Event()
        self._booted = threading.Event()
        self._emcy: list[EmcyError] = []
        self._emcy_unreported: EmcyError | None = None
        self._subscriptions: list[tuple[int, Callable[[int, bytearray, float], None]]] = [
            (0x700 + node_id, self._on_heartbeat),
            (0x080 + node_id, self._on_emcy),
            (0x180 + node_id, self._on_tpdo1),
            (0x280 + node_id, self._on_tpdo2),
        ]
        for cob_id, callback in self._subscriptions:
            net.network.subscribe(cob_id, callback)

    def _nmt_state_name(self) -> str:
        """The NMT state the last heartbeat reported, by name (for error messages)."""
        if self._nmt_state is None:
            return "none received"
        return NMT_STATE_NAMES.get(self._nmt_state, str(self._nmt_state))

    # -- receive callbacks (notifier thread) -------------------------------------------------

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        state = data[0] & 0x7F if data else -1
        self._heartbeat_t = self._clock()
        self._nmt_state = state
        if state == 0:
            self._booted.set()
        self._state_seen.set()

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        code, register, extra = _EMCY.unpack(bytes(data).ljust(8, b"\0"))
        entry = EmcyError(code, register, extra, timestamp)
        self._emcy.append(entry)
        if code & 0xFF00:
            self._emcy_unreported = entry
            LOG.warning("drive %s (node %d): EMCY %s", self.joint, self.node_id, entry)

    def _on_tpdo1(self, can_id: int, data: bytearray, timestamp: float) -> None:
        statusword, torque, position = self._tx1.unpack(data)
        with self._received:
            self._statusword, self._torque_raw, self._position = statusword, torque, position
            self.got |= 1
            if self.got == 3:
                self._received.notify_all()

    def _on_tpdo2(self, can_id: int, data: bytearray, timestamp: float) -> None:
        velocity, mode = self._tx2.unpack(data)
        with self._received:
            self._velocity, self._mode = velocity, mode
            self.got |= 2
            if self.got == 3:
                self._received.notify_all()

    # -- SDO helpers ---------------------------------------------------------------------------

    def _sdo(self, index: int, subindex: int = 0) -> Any:
        obj = self.node.sdo[index]
        return obj[subindex] if isinstance(obj, SdoRecord | SdoArray) else obj

    @contextlib.contextmanager
    def _sdo_errors(self, what: str, index: int, subindex: int) -> Iterator[None]:
        """Turn the ``canopen``/python-can errors of one SDO transfer into ours."""
        where = f"drive {self.joint} (node {self.node_id})"
        obj = f"0x{index:04X}:{subindex}"
        try:
            yield
        except SdoAbortedError as err:
            raise PlantFaultError(f"{where} refused {what} {obj}: {err}") from err
        except SdoCommunicationError as err:
            raise PlantTimeoutError(
                f"{where}: no SDO answer to {what} {obj} within {self.settings.sdo_timeout_s} s"
            ) from err
        except can.CanError as err:
            raise PlantConnectionError(f"{where}: SDO {what} {obj} not sent: {err}") from err
        except KeyError as err:
            raise ConfigError(
                f"object {obj} is not in the drive's EDS "
                f"({self.settings.eds_path or self.profile.eds_file})"
            ) from err

    def sdo_read(self, index: int, subindex: int = 0) -> int | str:
        """Upload one object (decoded by its data type).

        Raises:
            PlantTimeoutError: no answer within ``sdo_timeout_s``.
            PlantFaultError: the drive aborted the transfer.
            PlantConnectionError: the request could not be sent.
            ConfigError: the object is not in the EDS.
        """
        with self._sdo_errors("reading", index, subindex):
            return self._sdo(index, subindex).raw

    def sdo_write(self, index: int, subindex: int, value: int) -> None:
        """Download one integer object.

        Raises:
            PlantTimeoutError, PlantFaultError, PlantConnectionError, ConfigError: as
                :meth:`sdo_read`.
        """
        with self._sdo_errors(f"writing {value} to", index, subindex):
            self._sdo(index, subindex).raw = value

    # -- bring-up ------------------------------------------------------------------------------

    def nmt(self, command: int) -> None:
        self.net.send(0x000, bytes([command, self.node_id]))

    def reset_and_wait_bootup(self) -> None:
        """NMT reset node, then the boot-up message.

        Raises:
            PlantTimeoutError: no boot-up within ``boot_timeout_s``.
        """
        self._booted.clear()
        self.nmt(NMT_RESET_NODE)
        if not self._booted.wait(self.settings.boot_timeout_s):
            raise PlantTimeoutError(
                f"no boot-up from drive {self.joint} (node {self.node_id}) within "
                f"{self.settings.boot_timeout_s} s of an NMT reset: check power, the node id "
                f"and that the bus runs at {self.settings.bitrate} bit/s"
            )

    def identify(self) -> DriveInfo:
        """Device type, name, modes and torque unit, over SDO.

        Raises:
            PlantFaultError: not a CiA 402 drive, or (EPOS4) no cyclic synchronous torque.
        """
        device_type = int(self.sdo_read(0x1000))
        if device_type & 0xFFFF != CIA402_DEVICE_PROFILE:
            raise PlantFaultError(
                f"node {self.node_id}: device type 0x{device_type:08X} is not a CiA 402 drive"
            )
        name = str(self.sdo_read(0x1008)).strip("\0 ")
        modes_bits = int(self.sdo_read(0x6502))
        modes = tuple(decode_supported_modes(modes_bits))
        if self.profile is EPOS4 and not modes_bits >> 9 & 1:
            raise PlantFaultError(
                f"drive {name!r} (node {self.node_id}) offers {', '.join(modes) or 'no mode'}: "
                "no CYCLIC SYNCHRONOUS TORQUE; an EPOS2 needs can.profile = 'epos2'"
            )
        if self.profile is EPOS4:
            rated_nm = int(self.sdo_read(0x6076)) * 1e-6  # EPOS4: µN m
            per_count = rated_nm / 1000.0  # 0x6071/0x6077 are ‰ of rated torque
        else:
            k_t = self.settings.torque_constant_nm_per_a
            rated_nm = int(self.sdo_read(0x6410, 1)) * 1e-3 * k_t  # continuous current, mA
            per_count = k_t * 1e-3  # 0x2030/0x6078 are mA
        if not rated_nm > 0.0:
            raise PlantFaultError(f"drive {name!r} (node {self.node_id}) reports no rated torque")
        self._torque_unit_nm = per_count
        self.info = DriveInfo(self.node_id, name, self.profile.name, modes, rated_nm, per_count)
        return self.info

    def configure(self) -> None:
        """Liveness, mode, limits and PDO mapping over SDO (pre-operational)."""
        s = self.settings
        self.sdo_write(0x6007, 0, s.abort_connection_option)
        self.sdo_write(0x1017, 0, s.drive_heartbeat_ms)
        self.sdo_write(0x1016, 1, s.host_node_id << 16 | s.host_heartbeat_timeout_ms)
        self.sdo_write(0x6060, 0, self.profile.mode)
        motor_limit_nm = self.transmission.joint_to_motor_nm(self.torque_limit_nm)
        counts = math.ceil(abs(motor_limit_nm) / self._torque_unit_nm)
        self._target_limit = min(self.profile.target_limit, counts, 32767)
        if self.profile is EPOS4:
            self.sdo_write(0x6072, 0, self._target_limit)
        self.sdo_write(self.profile.target_index, 0, 0)
        n = self.node_id
        configure_pdo(self.sdo_write, RPDO_COM, RPDO_MAP, 0x200 + n, rx_entries(self.profile))
        configure_pdo(self.sdo_write, RPDO_COM + 1, RPDO_MAP + 1, 0x300 + n, ())
        configure_pdo(self.sdo_write, TPDO_COM, TPDO_MAP, 0x180 + n, tx1_entries(self.profile))
        configure_pdo(self.sdo_write, TPDO_COM + 1, TPDO_MAP + 1, 0x280 + n, TX2_ENTRIES)

    def start_operational(self) -> None:
        """NMT start, and a heartbeat that says OPERATIONAL.

        Raises:
            PlantTimeoutError: no such heartbeat within three heartbeat periods (+ 0.5 s).
        """
        timeout = 3 * self.settings.drive_heartbeat_ms / 1000.0 + 0.5
        deadline = time.monotonic() + timeout
        self._state_seen.clear()
        self.nmt(NMT_START)
        while self._nmt_state != NMT_STATE_OPERATIONAL:
            left = deadline - time.monotonic()
            if left <= 0.0:
                state = self._nmt_state_name()
                raise PlantTimeoutError(
                    f"drive {self.joint} (node {self.node_id}) did not report OPERATIONAL "
                    f"within {timeout:.2f} s of NMT start (last heartbeat: {state})"
                )
            self._state_seen.clear()
            self._state_seen.wait(min(left, 0.05))

    def statusword(self) -> State402:
        return decode_statusword(int(self.sdo_read(0x6041)))

    def enable_operation(self) -> State402:
        """Walk the CiA 402 state machine to *operation enabled* over SDO.

        Raises:
            PlantFaultError: the drive stays in FAULT after a fault reset (its cause is
                still there), or does not reach operation enabled.
        """
        state = self.statusword()
        steps = 0
        while state is not State402.OPERATION_ENABLED:
            cw = controlword_towards_enabled(state)
            if cw == CW_FAULT_RESET:
                self.sdo_write(0x6040, 0, CW_DISABLE_VOLTAGE)  # bit 7 needs a rising edge
            if cw is not None:
                self.sdo_write(0x6040, 0, cw)
            previous, state = state, self._wait_state_change(state)
            steps += 1
            if state is previous or steps > 8:
                extra = f"; last EMCY {self._emcy[-1]}" if self._emcy else ""
                raise PlantFaultError(
                    f"drive {self.joint} (node {self.node_id}) stays in {state.value} "
                    f"(controlword 0x{cw or 0:04X}){extra}"
                )
        mode = int(self.sdo_read(0x6061))
        if mode != self.profile.mode:
            raise PlantFaultError(
                f"drive {self.joint} (node {self.node_id}) shows mode {mode} in 0x6061, not "
                f"{self.profile.mode} ({self.profile.mode_name}): the mode was refused"
            )
        self._emcy_unreported = None
        return state

    def _wait_state_change(self, state: State402) -> State402:
        deadline = time.monotonic() + _STATE_STEP_TIMEOUT_S
        while True:
            now_state = self.statusword()
            if now_state is not state or time.monotonic() > deadline:
                return now_state
            time.sleep(0.002)

    def bring_up(self, reset: bool = True) -> DriveInfo:
        """Reset, identify, configure, start and enable: the drive holds zero torque."""
        if reset:
            self.reset_and_wait_bootup()
        info = self.identify()
        self.configure()
        self.start_operational()
        self.enable_operation()
        return info

    def fault_reset(self) -> None:
        """Clear a fault and enable again (after the safety supervisor was reset)."""
        self.enable_operation()

    # -- cyclic --------------------------------------------------------------------------------

    def send_torque(self, tau_nm: float, controlword: int = CW_ENABLE_OPERATION) -> None:
        """The RxPDO: controlword and the joint torque ``tau_nm`` (model convention, N m).

        Raises:
            PlantConnectionError: the frame was not sent.
        """
        self.net.send(*self.torque_frame(tau_nm, controlword))

    def torque_frame(
        self, tau_nm: float, controlword: int = CW_ENABLE_OPERATION
    ) -> tuple[int, bytes]:
        """The RxPDO of :meth:`send_torque`, to send (the plant batches all drives')."""
        counts = round(self.transmission.joint_to_motor_nm(tau_nm) / self._torque_unit_nm)
        counts = max(-self._target_limit, min(self._target_limit, counts))
        return 0x200 + self.node_id, self._rx.pack(controlword, counts)

    def check_alive(self, now: float) -> None:
        """Heartbeat supervision.

        Raises:
            PlantConnectionError: no heartbeat for ``drive_heartbeat_timeout_ms``, or the
                drive's heartbeat says it left OPERATIONAL (it rebooted or was stopped).
        """
        limit_s = self.settings.drive_heartbeat_timeout_ms / 1000.0
        if self._heartbeat_t is None or now - self._heartbeat_t > limit_s:
            age = (
                "never"
                if self._heartbeat_t is None
                else f"{(now - self._heartbeat_t) * 1e3:.0f} ms ago"
            )
            raise PlantConnectionError(
                f"drive {self.joint} (node {self.node_id}): heartbeat lost (last {age}, "
                f"limit {self.settings.drive_heartbeat_timeout_ms} ms)"
            )
        if self._nmt_state != NMT_STATE_OPERATIONAL:
            state = self._nmt_state_name()
            raise PlantConnectionError(
                f"drive {self.joint} (node {self.node_id}) left OPERATIONAL: heartbeat says {state}"
            )

    def sample(self) -> DriveSample:
        """Decode the last TxPDOs (call after both arrived).

        Raises:
            PlantFaultError: an EMCY not yet reported, or a state other than operation
                enabled (fault, quick stop, disabled by its own watchdog).
        """
        emcy = self._emcy_unreported
        if emcy is not None:
            self._emcy_unreported = None
            raise PlantFaultError(
                f"drive {self.joint} (node {self.node_id}): EMCY 0x{emcy.code:04X} "
                f"({emcy.get_desc() or 'unknown'}), error register 0x{emcy.register:02X}"
            )
        state = decode_statusword(self._statusword)
        if state is not State402.OPERATION_ENABLED:
            raise PlantFaultError(
                f"drive {self.joint} (node {self.node_id}) is in {state.value} "
                f"(statusword 0x{self._statusword:04X})"
            )
        t = self.transmission
        return DriveSample(
            state=state,
            q_rad=t.position_to_rad(self._position),
            qd_rad_s=t.rpm_to_rad_s(self._velocity),
            tau_nm=t.motor_to_joint_nm(self._torque_raw * self._torque_unit_nm),
            mode=self._mode,
        )

    def power_state(self) -> State402:
        """The CiA 402 power state of the last statusword the drive sent."""
        return decode_statusword(self._statusword)

    def heartbeat_age_s(self, now: float) -> float | None:
        """Seconds since the drive's last heartbeat (None: none came)."""
        return None if self._heartbeat_t is None else max(0.0, now - self._heartbeat_t)

    @property
    def emcy_log(self) -> list[EmcyError]:
        return list(self._emcy)

    # -- stop ------------------------------------------------------------------------------------

    def shutdown(self) -> list[str]:
        """Zero torque, disable voltage, stop supervising the host, pre-operational.

        Best effort: returns the failures (empty when all went through). After a bus failure
        nothing more is tried; after an SDO timeout (the drive is gone) only the NMT command,
        which needs no answer, is still sent.
        """
        problems: list[str] = []
        sdo_steps: list[tuple[str, int, int, int]] = [
            ("zero torque", self.profile.target_index, 0, 0),
            ("disable voltage", 0x6040, 0, CW_DISABLE_VOLTAGE),
            ("heartbeat consumer off", 0x1016, 1, 0),
        ]
        try:
            for what, index, subindex, value in sdo_steps:
                try:
                    self.sdo_write(index, subindex, value)
                except PlantTimeoutError as err:
                    problems.append(f"{what}: {err}")
                    break
                except (PlantFaultError, ConfigError) as err:
                    problems.append(f"{what}: {err}")
            self.nmt(NMT_PRE_OPERATIONAL)
        except PlantConnectionError as err:
            problems.append(f"bus: {err}")
        return problems

    def detach(self) -> None:
        """Unsubscribe from the network (the plant closes it next)."""
        for cob_id, callback in self._subscriptions:
            with contextlib.suppress(KeyError, ValueError):
                self.net.network.unsubscribe(cob_id, callback)
        self.net.network.nodes.pop(self.node_id, None)
