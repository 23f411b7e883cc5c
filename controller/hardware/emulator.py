"""A drive emulator: ``canopen.LocalNode`` s that behave like maxon EPOS4s, on a simulated leg.

Each active joint gets one emulated drive on the bus; together they drive one
:class:`~controller.runtime.plant.WorldStepper` (the foundation simulator), so the CAN plant can be
tested closed loop without hardware. What ``canopen.LocalNode`` gives (SDO server on the
EDS, NMT state, heartbeat producer, EMCY producer) is completed with the wiring it lacks:

* NMT reset sends a boot-up message and restores the EDS defaults (``LocalNode`` only
  changes its state);
* RxPDO data are decoded with the mapping the host wrote over SDO and written into the
  object dictionary at the next SYNC (synchronous RxPDOs), where the CiA 402 state machine
  (:func:`~controller.hardware.cia402.apply_controlword`) and the torque setpoint take them;
* a SYNC consumer: at each SYNC (only in OPERATIONAL) the world advances one period under
  the torque every enabled drive holds, then every drive sends its TxPDOs;
* heartbeat consumer (0x1016) with the abort-connection option (0x6007): if the host's
  heartbeat stops, the drive sends EMCY 0x8130 and disables (or faults, or quick-stops),
  and drops the lost host's RxPDO data still waiting for a SYNC (the check runs every quarter
  of the consumer time: it acts 1-1.25 consumer times after the last heartbeat);
* fault injection: drop or delay TxPDOs, stop the heartbeat, raise a fault (with EMCY),
  send an EMCY alone, go bus-off.

Timing: the world advances at each SYNC, except the very first, which only samples it — the
same sequence as :class:`~controller.runtime.plant.SimPlant`, so both give the same closed loop up
to the drive's quantisation (‰ of rated torque, encoder increments, rpm).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import can
import canopen
import numpy as np
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError
from numpy.typing import NDArray

from controller.hardware.cia301 import (
    ABORT_VALUE_RANGE,
    EMCY_HEARTBEAT,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    SYNC_COB_ID,
)
from controller.hardware.cia402 import STATUSWORD, State402, apply_controlword
from controller.hardware.encoders import BusEncoder
from controller.hardware.network import CanNetwork
from controller.hardware.pdo import (
    RPDO_COM,
    RPDO_MAP,
    TPDO_COM,
    TPDO_MAP,
    PdoCodec,
    PdoLayout,
    od_variable,
    read_layout,
)
from controller.hardware.profiles import EPOS4, DriveProfile, drive_profile
from controller.hardware.settings import CanSettings, Transmission
from controller.hardware.unixcan import UnixCanBus
from controller.model.conventions import JOINTS
from controller.runtime.plant import PlantConnectionError
from controller.runtime.sim_plant import WorldLog, WorldStepper
from controller.system.setup import SimulationSetup
from controller.types import JointState

LOG = logging.getLogger(__name__)

DEFAULT_RATED_TORQUE_UNM = 512_871
"""0x6076 of our emulated EPOS4, µN m: 4760 mA x 107746 µN m/A (a maxon EC motor's rating)."""
APPLIED_HISTORY = 200_000

_SUPPORTED_MODES: dict[str, frozenset[int]] = {
    "epos4": frozenset({1, 3, 6, 8, 9, 10}),  # 0x6502 = 0x3A5
    "epos2": frozenset({1, 3, 6, 7, -1, -2, -3}),
}


def _decoded_int(od: ODVariable, data: bytes) -> int:
    """The integer an SDO write carries (the objects the drive reacts to are all integers)."""
    value = od.decode_raw(data)
    if not isinstance(value, int):
        raise TypeError(
            f"object 0x{od.index:04X}:{od.subindex}: expected an integer, got {value!r}"
        )
    return value


class _ServiceNmt(NmtSlave):
    """An NMT slave whose heartbeat the emulator's service thread produces.

    ``NmtSlave`` starts a python-can cyclic task that cannot be joined; here the period is
    only recorded, and :meth:`DriveEmulator._service` sends the heartbeat, so the emulator
    stops every thread it started and a stopped heartbeat stays stopped.
    """

    def __init__(self, node_id: int, local_node: canopen.LocalNode) -> None:
        super().__init__(node_id, local_node)
        self.period_s = 0.0
        self.due = 0.0

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms
        self.period_s = heartbeat_time_ms / 1000.0
        self.due = time.monotonic()

    def stop_heartbeat(self) -> None:
        self.period_s = 0.0

    def update_heartbeat(self) -> None:
        """The state byte is read when the heartbeat is sent."""


class _EposNode(canopen.LocalNode):
    """``LocalNode`` with :class:`_ServiceNmt` in place of its NMT slave."""

    nmt: _ServiceNmt  # narrowed: the emulator's service thread reads its period and due time

    def __init__(self, node_id: int, od: canopen.ObjectDictionary) -> None:
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)
        self.nmt = _ServiceNmt(node_id, self)
        self.add_write_callback(self.nmt.on_write)


class EmulatedDrive:
    """One drive: a ``LocalNode`` plus the EPOS4 behaviour ``canopen`` leaves to the user."""

    def __init__(
        self,
        emulator: DriveEmulator,
        joint: str,
        node_id: int,
        profile: DriveProfile,
        od: canopen.ObjectDictionary,
        transmission: Transmission,
    ) -> None:
        self.emulator = emulator
        self.joint = joint
        self.index = JOINTS.index(joint)
        self.node_id = node_id
        self.profile = profile
        self.transmission = transmission
        self.od = od
        self.node = _EposNode(node_id, od)
        self.node.add_write_callback(self._on_write)
        self.state = State402.NOT_READY
        self._previous_cw = 0
        self._pending: dict[tuple[int, int], int] = {}
        self._rpdos: list[tuple[int, PdoCodec]] = []
        self._tpdos: list[tuple[int, PdoCodec]] = []
        self._tpdo_keys: list[tuple[int, PdoCodec, list[tuple[int, int]]]] = []
        self._vars: dict[tuple[int, int], ODVariable] = {}
        self.fault_persistent = False
        self._fault_code = 0
        self.heartbeat_stopped = False
        self._host_timeout_s = 0.0
        self._host_seen: float | None = None
        self.abort_events = 0

    # -- object dictionary ---------------------------------------------------------------------

    def var(self, index: int, subindex: int = 0) -> ODVariable:
        key = (index, subindex)
        v = self._vars.get(key)
        if v is None:
            v = self._vars[key] = od_variable(self.od, index, subindex)
        return v

    def get(self, index: int, subindex: int = 0) -> Any:
        return self.var(index, subindex).decode_raw(self.node.get_data(index, subindex))

    def set(self, index: int, subindex: int, value: Any) -> None:
        """Write a value as the drive itself does (read-only objects included)."""
        self.node.set_data(index, subindex, self.var(index, subindex).encode_raw(value))

    def _set_state(self, state: State402) -> None:
        self.state = state
        self.set(0x6041, 0, STATUSWORD[state])

    # -- power, NMT ----------------------------------------------------------------------------

    def power_on(self) -> None:
        """Boot: EDS defaults, 402 state *switch on disabled*, boot-up, pre-operational."""
        nmt = self.node.nmt
        nmt.stop_heartbeat()
        self.node.data_store.clear()
        self._pending.clear()
        self._unsubscribe_rpdos()
        self._tpdos, self._tpdo_keys = [], []
        self._previous_cw = 0
        self._host_timeout_s = 0.0
        self._host_seen = None
        if self.profile is EPOS4:
            self.set(0x6076, 0, self.emulator.rated_value)
        else:
            self.set(0x6410, 1, self.emulator.rated_value)
        self._set_state(State402.SWITCH_ON_DISABLED)
        nmt.send_command(NMT_RESET_NODE)  # state 0: sends the boot-up message
        nmt.send_command(NMT_PRE_OPERATIONAL)  # starts the heartbeat if 0x1017 > 0
        if self.fault_persistent:  # its cause is still there: a reboot faults again
            self.fault(self._fault_code, persistent=True)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        command, node = data[0], data[1]
        if node not in (0, self.node_id):
            return
        self.emulator.disarm()
        with self.emulator.lock:
            if command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                self.power_on()
            elif command == NMT_START:
                self._enter_operational()
            elif command in (NMT_STOP, NMT_PRE_OPERATIONAL):
                self._unsubscribe_rpdos()
                self._tpdos, self._tpdo_keys = [], []

    def _enter_operational(self) -> None:
        """Read the PDO mapping the host wrote, subscribe the RxPDOs."""
        self._unsubscribe_rpdos()
        layouts_rx = [read_layout(self.get, RPDO_COM + n, RPDO_MAP + n) for n in range(2)]
        layouts_tx = [read_layout(self.get, TPDO_COM + n, TPDO_MAP + n) for n in range(2)]
        self._rpdos = [(lay.cob_id, PdoCodec(lay.entries, self.od)) for lay in _usable(layouts_rx)]
        self._tpdos = [(lay.cob_id, PdoCodec(lay.entries, self.od)) for lay in _usable(layouts_tx)]
        self._tpdo_keys = [
            (cob, codec, [(e.index, e.subindex) for e in codec.entries])
            for cob, codec in self._tpdos
        ]
        network = self.emulator.net.network
        for cob_id, _ in self._rpdos:
            network.subscribe(cob_id, self._on_rpdo)

    def _unsubscribe_rpdos(self) -> None:
        network = self.emulator.net.network
        for cob_id, _ in self._rpdos:
            if cob_id in network.subscribers and self._on_rpdo in network.subscribers[cob_id]:
                network.unsubscribe(cob_id, self._on_rpdo)
        self._rpdos = []

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    # -- SDO / internal writes -----------------------------------------------------------------

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        self.emulator.disarm()  # a state, a mode or a setpoint the armed TxPDOs may not show
        if index == 0x6040:
            self._controlword(_decoded_int(od, data))
        elif index == 0x6060:
            mode = od.decode_raw(data)
            if mode not in _SUPPORTED_MODES[self.profile.name]:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.set(0x6061, 0, mode)
        elif index == 0x1016 and subindex == 1:
            value = _decoded_int(od, data)
            self._host_timeout_s = (value & 0xFFFF) / 1000.0
            self._host_seen = None

    def _controlword(self, cw: int) -> None:
        new = apply_controlword(self.state, cw, self._previous_cw)
        if self.state is State402.FAULT and new is not State402.FAULT:
            if self.fault_persistent:
                new = State402.FAULT
            else:
                self.set(0x603F, 0, 0)
                self.set(0x1001, 0, 0)
                self.node.emcy.reset()
        self._previous_cw = cw
        if new is not self.state:
            self._set_state(new)

    # -- cyclic --------------------------------------------------------------------------------

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        for cob_id, codec in self._rpdos:
            if cob_id == can_id:
                values = codec.unpack(bytes(data).ljust(codec.size, b"\0"))
                if self.emulator._ahead is not None:
                    self.emulator.disarm()  # a second RxPDO in one period
                with self.emulator.lock:
                    for entry, value in zip(codec.entries, values, strict=True):
                        self._pending[(entry.index, entry.subindex)] = value
                if self.emulator.precompute:
                    self.emulator.compute_ahead()

    def commit_rpdos(self) -> None:
        """SYNC: synchronous RxPDO data take effect (controlword first)."""
        pending, self._pending = self._pending, {}
        for (index, subindex), value in sorted(
            pending.items(), key=lambda kv: kv[0] != (0x6040, 0)
        ):
            self.set(index, subindex, value)

    def torque_command_nm(self) -> float:
        """The joint torque this drive holds over the next period (0 unless enabled)."""
        return self._torque_in(self.state, None)

    def after_commit(self) -> tuple[State402, float] | None:
        """The 402 state and the torque it will hold once the next SYNC commits the RxPDO
        data received so far, as :meth:`commit_rpdos` then :meth:`torque_command_nm` would
        give them; None when no RxPDO came since the last SYNC (the host has not written
        yet)."""
        if not self._pending:
            return None
        state = self.state
        cw = self._pending.get((0x6040, 0))
        if cw is not None:
            new = apply_controlword(state, cw, self._previous_cw)
            if state is State402.FAULT and self.fault_persistent:
                new = State402.FAULT
            state = new
        return state, self._torque_in(state, self._pending.get((self.profile.target_index, 0)))

    def torque_after_commit_nm(self) -> float | None:
        """The torque of :meth:`after_commit` (None before the host's RxPDO)."""
        ahead = self.after_commit()
        return None if ahead is None else ahead[1]

    def _torque_in(self, state: State402, counts: int | None) -> float:
        if state is not State402.OPERATION_ENABLED or not self.operational:
            return 0.0
        if self.get(0x6061) != self.profile.mode:
            return 0.0
        counts = int(self.get(self.profile.target_index) if counts is None else counts)
        if self.profile is EPOS4:
            limit = int(self.get(0x6072))
            counts = max(-limit, min(limit, counts))
        return self.transmission.motor_to_joint_nm(counts * self.emulator.torque_per_count_nm)

    def publish(self, q_rad: float, qd_rad_s: float, tau_nm: float) -> list[tuple[int, bytes]]:
        """Update the process values; the TxPDO frames to send (none unless OPERATIONAL)."""
        values = self.process_values(q_rad, qd_rad_s, tau_nm)
        self.store_process_values(values)
        return self.tpdo_frames(self.state, values) if self.operational else []

    def process_values(
        self, q_rad: float, qd_rad_s: float, tau_nm: float
    ) -> dict[tuple[int, int], int]:
        """Position (increments), velocity (rpm) and torque actual (counts) at a sample."""
        t = self.transmission
        counts = round(t.joint_to_motor_nm(tau_nm) / self.emulator.torque_per_count_nm)
        return {
            (0x6064, 0): t.rad_to_position(q_rad),
            (0x606C, 0): t.rad_s_to_rpm(qd_rad_s),
            (self.profile.actual_index, 0): max(-32768, min(32767, counts)),
        }

    def store_process_values(self, values: dict[tuple[int, int], int]) -> None:
        """Into the object dictionary, for SDO reads (no write callback watches them: the
        drive writes them itself, so :meth:`set`'s callbacks are skipped)."""
        store = self.node.data_store
        for (index, subindex), value in values.items():
            store.setdefault(index, {})[subindex] = self.var(index, subindex).encode_raw(value)

    def tpdo_frames(
        self, state: State402, values: dict[tuple[int, int], int]
    ) -> list[tuple[int, bytes]]:
        """The TxPDOs in 402 state ``state`` with the process values ``values`` (any other
        mapped object read from the object dictionary): what :meth:`publish` sends."""
        known = {**values, (0x6041, 0): STATUSWORD[state]}
        return [
            (cob, codec.pack(*(known[k] if k in known else self.get(*k) for k in keys)))
            for cob, codec, keys in self._tpdo_keys
        ]

    # -- faults ----------------------------------------------------------------------------------

    def fault(self, code: int, persistent: bool) -> None:
        """Fault reaction: torque off, FAULT, EMCY with ``code``."""
        self.fault_persistent = persistent
        self._fault_code = code
        self._set_state(State402.FAULT_REACTION_ACTIVE)
        register = (
            0x01
            | (0x10 if code & 0xF000 == 0x8000 else 0)
            | (0x02 if code & 0xF000 == 0x2000 else 0)
        )
        self.set(0x603F, 0, code)
        self.set(0x1001, 0, register)
        self._set_state(State402.FAULT)
        self.node.emcy.send(code, register)

    def heartbeat_due(self, now: float) -> bytes | None:
        """The heartbeat frame if one is due now (state byte), else None."""
        nmt = self.node.nmt
        if nmt.period_s <= 0.0 or self.heartbeat_stopped or now < nmt.due:
            return None
        nmt.due = max(nmt.due + nmt.period_s, now - nmt.period_s)
        return bytes([nmt._state & 0x7F])

    def host_heartbeat(self, now: float) -> None:
        self._host_seen = now

    def check_host(self, now: float) -> None:
        """Consumer heartbeat: act on 0x6007 once the host is silent for too long."""
        if self._host_timeout_s <= 0.0 or self._host_seen is None:
            return
        if now - self._host_seen <= self._host_timeout_s:
            return
        self._host_seen = None  # act once per loss
        self.abort_events += 1
        # The lost host's synchronous RxPDO data, buffered for a SYNC that it will never send,
        # must not take effect at a later one: its controlword "enable operation" would lead
        # a quick-stopped drive straight back to OPERATION ENABLED (CiA 402 transition 16).
        self._pending = {}
        option = int(self.get(0x6007))
        LOG.warning("emulated drive %d: host heartbeat lost, abort option %d", self.node_id, option)
        if option == 1:
            self.fault(EMCY_HEARTBEAT, persistent=False)
            return
        self.node.emcy.send(EMCY_HEARTBEAT, 0x11)
        if option == 2 and self.state is not State402.FAULT:
            self._set_state(State402.SWITCH_ON_DISABLED)
        elif option == 3 and self.state is State402.OPERATION_ENABLED:
            self._set_state(State402.QUICK_STOP_ACTIVE)


def _usable(layouts: list[PdoLayout]) -> list[PdoLayout]:
    return [lay for lay in layouts if lay.enabled and lay.entries]


class SimulatedEncoder:
    """A passive joint's absolute encoder, reading the emulated leg (quantised to its counts).

    ``inject_nan()`` makes it return NaN, as a broken SPI transfer decoded without a check
    would, so the safety supervisor's non-finite trip can be tested end to end.
    """

    def __init__(self, emulator: DriveEmulator, joint: str, counts_per_rev: int) -> None:
        self._emulator = emulator
        self._index = JOINTS.index(joint)
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self.nan = False

    def inject_nan(self, on: bool = True) -> None:
        with self._emulator.lock:  # not between the frames packed ahead and their arming
            self.nan = on
            self._emulator.disarm()

    def read(self, sample: JointState | None = None) -> tuple[float, float]:
        """The reading at ``sample`` (default: the emulator's latest)."""
        if self.nan:
            return math.nan, math.nan
        state = self._emulator.sample if sample is None else sample
        if state is None:
            return math.nan, math.nan
        q = round(float(state.q_rad[self._index]) / self._rad_per_count) * self._rad_per_count
        return q, float(state.qd_rad_s[self._index])


@dataclass(frozen=True, slots=True)
class _Ahead:
    """A period computed when the RxPDOs came (:meth:`DriveEmulator.compute_ahead`)."""

    command: NDArray[np.float64]
    sample: JointState
    delivered: NDArray[np.float64]
    encoder_frames: list[tuple[int, bytes]]
    values: list[dict[tuple[int, int], int]]
    frames: list[tuple[int, bytes]]
    signature: tuple[Any, ...]


class DriveEmulator:
    """Emulated EPOS4 (or EPOS2) drives for the active joints of a simulated leg, on one bus.

    Args:
        setup: the simulated patient and exoskeleton (its active joints get drives).
        settings: bus, node ids and profile (the same as the host's).
        bus: a bus to use (kept open on close); else one is opened from the settings (on
            ``virtual``, the same channel name reaches the host's bus in this process).
        record: keep the world's hidden truth in :attr:`log`.
        rated_torque_unm: EPOS4 0x6076, µN m (EPOS2: continuous current 0x6410:01, mA).
        encoder_counts_per_rev: resolution of the simulated passive-joint encoders.
        bus_encoders: joint -> CAN id: the passive joints' encoders also report on the bus
            (:class:`~controller.hardware.encoders.BusEncoder` frames, sent at each SYNC
            before the drives' TxPDOs), for a host in another process.
        precompute: advance the world when the RxPDOs arrive, not at the SYNC
            (:meth:`compute_ahead`; the emulator's own process turns it on).
    """

    def __init__(
        self,
        setup: SimulationSetup,
        settings: CanSettings,
        bus: can.BusABC | None = None,
        *,
        record: bool = False,
        rated_torque_unm: int = DEFAULT_RATED_TORQUE_UNM,
        encoder_counts_per_rev: int = 2**19,
        bus_encoders: Mapping[str, int] | None = None,
        precompute: bool = False,
    ) -> None:
        self.setup = setup
        self.settings = settings
        self.profile = drive_profile(settings.profile)
        self.rated_value = rated_torque_unm if self.profile is EPOS4 else 4760
        self.torque_per_count_nm = (
            rated_torque_unm * 1e-9
            if self.profile is EPOS4
            else settings.torque_constant_nm_per_a * 1e-3
        )
        self.lock = threading.RLock()
        self.world = WorldStepper(setup, record)
        self._bus = bus
        self.net: CanNetwork = CanNetwork.__new__(CanNetwork)  # opened by start()
        self.drives: list[EmulatedDrive] = []
        exo = setup.exoskeleton
        path = settings.eds_path or str(self.profile.eds_path())
        for joint, active in zip(JOINTS, exo.active_mask, strict=True):
            if active:
                node_id = settings.node_ids[joint]
                od = canopen.import_od(path, node_id)
                self.drives.append(
                    EmulatedDrive(
                        self, joint, node_id, self.profile, od, settings.transmissions[joint]
                    )
                )
        self.encoders: dict[str, SimulatedEncoder] = {
            joint: SimulatedEncoder(self, joint, encoder_counts_per_rev)
            for joint, passive in zip(JOINTS, exo.passive_mask, strict=True)
            if passive
        }
        self._bus_encoders = [
            (cob_id, self.encoders[joint], BusEncoder(cob_id, encoder_counts_per_rev))
            for joint, cob_id in (bus_encoders or {}).items()
            if joint in self.encoders
        ]
        self.sample: JointState | None = None
        self.precompute = precompute
        self._ahead: _Ahead | None = None
        self._armed = False
        self._changes = 0  # disarm() calls, so a period packed across a change is not armed
        self._reply_bus: UnixCanBus | None = None
        self.changed_after_rpdo = 0
        """SYNCs whose torque changed after it was computed ahead (:meth:`compute_ahead`)."""
        self._tau_nm = np.zeros(3)
        self.syncs = 0
        self.applied_torque_nm: deque[NDArray[np.float64]] = deque(maxlen=APPLIED_HISTORY)
        """Torque every drive held after each SYNC (the last :data:`APPLIED_HISTORY`)."""
        self._drop_tpdos: int | None = 0
        self._delay_s = 0.0
        self._timers: list[threading.Timer] = []
        self._bus_off = False
        self._stop = threading.Event()
        self._service_thread: threading.Thread | None = None
        self._started = False

    @property
    def log(self) -> WorldLog | None:
        return self.world.log

    def drive(self, joint: str | None = None) -> EmulatedDrive:
        """The drive of ``joint`` (default: the first active joint)."""
        if joint is None:
            return self.drives[0]
        return next(d for d in self.drives if d.joint == joint)

    # -- lifecycle -------------------------------------------------------------------------------

    def start(self) -> DriveEmulator:
        """Open the bus, power the drives on (boot-up), start the heartbeat service thread."""
        self.net = CanNetwork.from_settings(self.settings, self._bus).connect()
        self._reply_bus = self.net.bus if isinstance(self.net.bus, UnixCanBus) else None
        network = self.net.network
        for drive in self.drives:
            network.add_node(drive.node)
            network.subscribe(0x000, drive._on_nmt)
        network.subscribe(SYNC_COB_ID, self._on_sync)
        network.subscribe(0x700 + self.settings.host_node_id, self._on_host_heartbeat)
        with self.lock:
            for drive in self.drives:
                drive.power_on()
        self._service_thread = threading.Thread(
            target=self._service, name="exotutor-emulator-service", daemon=True
        )
        self._service_thread.start()
        self._started = True
        return self

    def close(self) -> None:
        """Stop everything the emulator started. Idempotent."""
        self._stop.set()
        if self._service_thread is not None:
            self._service_thread.join(timeout=2.0)
            self._service_thread = None
        for timer in self._timers:
            timer.cancel()
            timer.join(timeout=1.0)
        self._timers.clear()
        if not self._started:
            return
        self._started = False
        self.net.close()

    def __enter__(self) -> DriveEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- bus callbacks (the emulator's notifier thread) -------------------------------------------

    def _on_host_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = time.monotonic()
        with self.lock:
            for drive in self.drives:
                if drive._host_timeout_s > 0.0:
                    drive.host_heartbeat(now)

    def _service(self) -> None:
        """Heartbeats out, host heartbeat supervised in: every drive, until closed."""
        check_s = max(0.001, self.settings.host_heartbeat_timeout_ms / 4000.0)
        while not self._stop.is_set():
            now = time.monotonic()
            frames: list[tuple[int, bytes]] = []
            wait = check_s
            with self.lock:
                if not self._bus_off:
                    for drive in self.drives:
                        frame = drive.heartbeat_due(now)
                        if frame is not None:
                            frames.append((0x700 + drive.node_id, frame))
                        drive.check_host(now)
                        nmt = drive.node.nmt
                        if nmt.period_s > 0.0:
                            wait = min(wait, max(0.0, nmt.due - now))
            self._send_frames(frames)
            self._stop.wait(max(0.0005, wait))

    def compute_ahead(self) -> None:
        """Advance the world as soon as every enabled drive has its RxPDO for the next SYNC.

        The SYNC then only sends, so the host's SYNC-to-TxPDO wait no longer contains the
        leg's physics nor the packing of the frames (a real drive samples at SYNC; its
        physics is the world's): the TxPDOs (and the bus encoders' frames) are packed here,
        for the 402 state each drive will be in once the SYNC commits its RxPDO. The result
        is the same as computing at the SYNC unless the drive's state changes in between (an
        SDO write, an injected fault, a lost heartbeat, a second RxPDO): the period then runs
        under the torque known at the last RxPDO, as if the change came just after the SYNC,
        and the frames are packed again at the SYNC. Runs on the notifier thread, as
        :meth:`_on_sync`.
        """
        if self.sample is None or self._ahead is not None:
            return
        with self.lock:
            if self._bus_off:
                return
            command = np.zeros(3)
            states: list[State402] = []
            changes = self._changes
            for drive in self.drives:
                state = drive.state
                if drive.operational and drive._rpdos:
                    after = drive.after_commit()
                    if after is None:
                        return  # not every drive has written yet
                    state, command[drive.index] = after
                states.append(state)
        sample, truth = self.world.advance(command)
        delivered = truth.tau_robot_nm
        with self.lock:
            encoder_frames = self._encoder_frames(sample)
            values = [
                drive.process_values(*self._joint_sample(drive, sample, delivered))
                for drive in self.drives
            ]
            frames: list[tuple[int, bytes]] = []
            for drive, state, v in zip(self.drives, states, values, strict=True):
                if drive.operational:
                    frames += drive.tpdo_frames(state, v)
            expected = self._signature(states, [d.operational for d in self.drives])
            self._ahead = _Ahead(
                command, sample, delivered, encoder_frames, values, frames, expected
            )
            if self._drop_tpdos == 0 and self._delay_s <= 0.0 and self._changes == changes:
                self._arm(encoder_frames + frames)  # nothing changed while the world advanced

    def _arm(self, frames: list[tuple[int, bytes]]) -> None:
        """Have the bus send ``frames`` the moment the SYNC comes (where it can:
        ``exotutor-unix``; elsewhere :meth:`_on_sync` sends them)."""
        bus = self._reply_bus
        if bus is None or not frames:
            return
        bus.arm_reply(
            SYNC_COB_ID,
            [can.Message(arbitration_id=c, data=d, is_extended_id=False) for c, d in frames],
        )
        self._armed = True

    def disarm(self) -> None:
        """Something the armed TxPDOs depend on changed (a 402 state, an SDO write, NMT, an
        injection, a second RxPDO): :meth:`_on_sync` packs them again. Any thread."""
        self._changes += 1
        if self._armed and self._reply_bus is not None:
            self._armed = False
            self._reply_bus.arm_reply(SYNC_COB_ID, None)

    def _take_reply(self) -> bool:
        """Whether the armed TxPDOs went out for this SYNC (asked of the bus, whatever
        disarmed them since: they must not go out twice)."""
        bus = self._reply_bus
        if bus is None:
            return False
        taken = bus.take_replied()
        if self._armed and not taken:
            bus.arm_reply(SYNC_COB_ID, None)
        self._armed = False
        return taken

    @staticmethod
    def _joint_sample(
        drive: EmulatedDrive, sample: JointState, delivered: NDArray[np.float64]
    ) -> tuple[float, float, float]:
        i = drive.index
        return float(sample.q_rad[i]), float(sample.qd_rad_s[i]), float(delivered[i])

    def _signature(self, states: list[State402], operational: list[bool]) -> tuple[Any, ...]:
        """What the frames packed ahead depend on besides the sample."""
        return (*states, *operational, *(e.nan for e in self.encoders.values()))

    def _encoder_frames(self, sample: JointState) -> list[tuple[int, bytes]]:
        frames = []
        for cob_id, simulated, wire in self._bus_encoders:
            q, qd = simulated.read(sample)
            if math.isfinite(q) and math.isfinite(qd):  # a broken transfer sends nothing
                frames.append((cob_id, wire.encode(q, qd)))
        return frames

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        # The physics runs outside the lock, so the heartbeat service is never held up by it
        # (only this thread touches the world).
        replied = self._take_reply()  # first: the commit's writes disarm
        with self.lock:
            if self._bus_off:
                return
            for drive in self.drives:
                drive.commit_rpdos()
            self.syncs += 1
            command = np.zeros(3)
            for drive in self.drives:
                command[drive.index] = drive.torque_command_nm()
            signature = self._signature(
                [d.state for d in self.drives], [d.operational for d in self.drives]
            )
        ahead, self._ahead = self._ahead, None
        if self.sample is None:
            sample, delivered = self.world.first(), np.zeros(3)
        elif ahead is not None:
            held, sample, delivered = ahead.command, ahead.sample, ahead.delivered
            if not np.array_equal(held, command):
                self.changed_after_rpdo += 1
            self.applied_torque_nm.append(held)
        else:
            sample, truth = self.world.advance(command)
            self.applied_torque_nm.append(command)
            delivered = truth.tau_robot_nm
        self.sample = sample
        with self.lock:
            if ahead is not None and (replied or ahead.signature == signature):
                if not replied:  # (a change after the reply went out came after the SYNC)
                    self.transmit(ahead.frames, ahead.encoder_frames)  # first: the host waits
                for drive, values in zip(self.drives, ahead.values, strict=True):
                    drive.store_process_values(values)
                return
        encoder_frames = self._encoder_frames(sample)
        with self.lock:
            frames: list[tuple[int, bytes]] = []
            for drive in self.drives:
                frames += drive.publish(*self._joint_sample(drive, sample, delivered))
            self.transmit(frames, encoder_frames)

    def transmit(
        self, frames: list[tuple[int, bytes]], others: list[tuple[int, bytes]] | None = None
    ) -> None:
        """Send one SYNC's TxPDOs, or drop or delay them as injected; ``others`` (the bus
        encoders' frames, which no injection touches) go first, in the same batch."""
        others = others or []
        if self._drop_tpdos is None:
            self._send_frames(others)
            return
        if self._drop_tpdos > 0:
            self._drop_tpdos -= 1
            self._send_frames(others)
            return
        if self._delay_s > 0.0:
            self._send_frames(others)
            timer = threading.Timer(self._delay_s, self._send_frames, args=(frames,))
            timer.daemon = True
            self._timers = [t for t in self._timers if t.is_alive()]
            self._timers.append(timer)
            timer.start()
            return
        self._send_frames(others + frames)

    def _send_frames(self, frames: list[tuple[int, bytes]]) -> None:
        """In order, in one batch where the bus allows (one wake-up of the host)."""
        if not frames:
            return
        with contextlib.suppress(PlantConnectionError):  # a drive that cannot send is silent
            self.net.send_many(frames)

    # -- fault injection ---------------------------------------------------------------------------

    def drop_tpdos(self, count: int | None = None) -> None:
        """Drop the TxPDOs of the next ``count`` SYNCs (``None``: all, until cleared)."""
        with self.lock:  # after a compute_ahead that armed, before one that would
            self.disarm()
            self._drop_tpdos = count

    def delay_tpdos(self, delay_s: float) -> None:
        """Send the TxPDOs ``delay_s`` late (a loaded drive or a busy bus)."""
        with self.lock:
            self.disarm()
            self._delay_s = delay_s

    def stop_heartbeat(self, joint: str | None = None) -> None:
        """The drive stops producing its heartbeat (its NMT state is otherwise unchanged)."""
        with self.lock:
            self.drive(joint).heartbeat_stopped = True

    def raise_fault(
        self, code: int = 0x3210, *, persistent: bool = False, joint: str | None = None
    ) -> None:
        """A drive fault (default 0x3210 over-voltage): FAULT state, zero torque, EMCY.

        ``persistent``: the cause stays, so a fault reset does not clear it.
        """
        with self.lock:
            self.drive(joint).fault(code, persistent)

    def send_emcy(self, code: int = 0x4210, joint: str | None = None) -> None:
        """An EMCY alone (default 0x4210 temperature), state unchanged."""
        with self.lock:
            self.drive(joint).node.emcy.send(code, 0x09)

    def bus_off(self) -> None:
        """The drives leave the bus: no TxPDO, no heartbeat, no SDO answer any more.

        The emulator's bus is shut down (outside the lock: its receive thread may be waiting
        for it); :meth:`close` still cleans up.
        """
        with self.lock:
            self.disarm()
            self._bus_off = True
        self.net.close()

    def clear_faults(self) -> None:
        """Undo the injections (a persistent fault becomes clearable by a fault reset)."""
        with self.lock:
            self._drop_tpdos = 0
            self._delay_s = 0.0
            for drive in self.drives:
                drive.fault_persistent = False
                drive.heartbeat_stopped = False
