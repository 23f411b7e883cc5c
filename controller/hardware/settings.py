"""Settings of the CAN hardware path: bus, node ids, liveness, and each joint's transmission.

Every value that differs between two benches (interface, channel, bit rate, node ids, gear
ratio, encoder resolution) lives here and nowhere else; the protocol code takes a
:class:`CanSettings` and an injected bus, never a hard-coded channel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from controller.errors import ConfigError
from controller.model.conventions import JOINTS

BITRATES: tuple[int, ...] = (500_000, 1_000_000)
"""Bit rates the bus-load budget was made for (seed 002 §6.2: the seed ran 500 kbit/s)."""

PROFILES: tuple[str, ...] = ("epos4", "epos2")

ABORT_CONNECTION_OPTIONS: dict[int, str] = {
    0: "no action",
    1: "fault",
    2: "disable voltage",
    3: "quick stop",
}
"""CiA 402 object 0x6007: what the drive does when it loses the host (heartbeat timeout)."""


@dataclass(frozen=True, slots=True)
class Transmission:
    """From motor units (encoder increments, rpm, motor torque) to the joint (model convention).

    Attributes:
        gear_ratio: motor revolutions per joint revolution (our default 100, a knee rSEA
            gearbox; set it to your gearbox's).
        increments_per_motor_rev: motor encoder increments per revolution (quadrature counts:
            4 x the encoder's counts per turn; default 4096 for a 1024-count encoder).
        direction: +1 when a positive motor turn is a positive model angle, else -1.
        offset_rad: model joint angle at position actual 0 (set at commissioning: an EPOS
            incremental encoder needs a reference).
        efficiency: gearbox efficiency; joint torque = motor torque x ratio x efficiency.
    """

    gear_ratio: float = 100.0
    increments_per_motor_rev: int = 4096
    direction: int = 1
    offset_rad: float = 0.0
    efficiency: float = 1.0

    def __post_init__(self) -> None:
        if not (1.0 <= self.gear_ratio <= 1000.0):
            raise ConfigError(
                f"can.transmission.gear_ratio = {self.gear_ratio}: allowed range is 1-1000"
            )
        if not (4 <= self.increments_per_motor_rev <= 2**24):
            raise ConfigError(
                "can.transmission.increments_per_motor_rev = "
                f"{self.increments_per_motor_rev}: allowed range is 4-16777216"
            )
        if self.direction not in (1, -1):
            raise ConfigError(
                f"can.transmission.direction = {self.direction}: allowed values are 1, -1"
            )
        if not math.isfinite(self.offset_rad) or abs(self.offset_rad) > 2 * math.pi:
            raise ConfigError(
                f"can.transmission.offset_rad = {self.offset_rad}: allowed range is -2pi..2pi"
            )
        if not (0.1 <= self.efficiency <= 1.0):
            raise ConfigError(
                f"can.transmission.efficiency = {self.efficiency}: allowed range is 0.1-1"
            )

    @property
    def rad_per_increment(self) -> float:
        """Joint angle of one motor encoder increment, rad."""
        return 2.0 * math.pi / (self.increments_per_motor_rev * self.gear_ratio)

    @property
    def rad_s_per_rpm(self) -> float:
        """Joint velocity of one motor rpm, rad/s."""
        return 2.0 * math.pi / 60.0 / self.gear_ratio

    def position_to_rad(self, increments: int) -> float:
        return self.offset_rad + self.direction * increments * self.rad_per_increment

    def rad_to_position(self, q_rad: float) -> int:
        return round(self.direction * (q_rad - self.offset_rad) / self.rad_per_increment)

    def rpm_to_rad_s(self, rpm: int) -> float:
        return self.direction * rpm * self.rad_s_per_rpm

    def rad_s_to_rpm(self, qd_rad_s: float) -> int:
        return round(self.direction * qd_rad_s / self.rad_s_per_rpm)

    def motor_to_joint_nm(self, motor_nm: float) -> float:
        return self.direction * motor_nm * self.gear_ratio * self.efficiency

    def joint_to_motor_nm(self, joint_nm: float) -> float:
        return self.direction * joint_nm / (self.gear_ratio * self.efficiency)


def _default_node_ids() -> dict[str, int]:
    return {"knee": 1, "hip": 2, "ankle": 3}


def _default_transmissions() -> dict[str, Transmission]:
    return {joint: Transmission() for joint in JOINTS}


@dataclass(frozen=True, slots=True)
class CanSettings:
    """The bus and the drives on it.

    Attributes:
        interface: python-can interface name (``socketcan``, ``pcan``, ``kvaser``, ``virtual``,
            ``exotutor-unix`` ...). The default ``virtual`` needs no hardware;
            ``exotutor-unix`` (ours) crosses processes on one machine (docs/hardware.md).
        channel: python-can channel (``can0``, ``PCAN_USBBUS1`` ...).
        bitrate: 500000 or 1000000 bit/s.
        profile: ``epos4`` (cyclic synchronous torque) or ``epos2`` (current mode).
        node_ids: CANopen node id of the drive of each active joint.
        host_node_id: node id whose heartbeat the host produces (0x700 + id).
        host_heartbeat_ms: period of the host's heartbeat, ms.
        host_heartbeat_timeout_ms: the drive's consumer heartbeat time (0x1016), ms: after
            this long without the host the drive applies ``abort_connection_option``.
        drive_heartbeat_ms: the drive's producer heartbeat time (0x1017), ms.
        drive_heartbeat_timeout_ms: the host declares the drive lost after this long, ms.
        abort_connection_option: 0x6007; default 2, disable voltage: a dead host leaves the
            joint free instead of braking it (quick stop, 3, is maxon's default).
        boot_timeout_s: wait for the boot-up message after an NMT reset, s.
        sdo_timeout_s: SDO response timeout, s.
        tpdo_timeout_s: wait for the TxPDOs after each SYNC, s; ``None``: 60 % of the period.
        torque_constant_nm_per_a: motor torque constant k_t, N m/A (EPOS2 current mode).
        eds_path: an EDS/DCF to use instead of the project's minimal one (e.g. maxon's).
        transmissions: gear and encoder of each joint.
    """

    interface: str = "virtual"
    channel: str = "exotutor"
    bitrate: int = 500_000
    profile: str = "epos4"
    node_ids: Mapping[str, int] = field(default_factory=_default_node_ids)
    host_node_id: int = 100
    host_heartbeat_ms: int = 50
    host_heartbeat_timeout_ms: int = 150
    drive_heartbeat_ms: int = 50
    drive_heartbeat_timeout_ms: int = 200
    abort_connection_option: int = 2
    boot_timeout_s: float = 2.0
    sdo_timeout_s: float = 0.5
    tpdo_timeout_s: float | None = None
    torque_constant_nm_per_a: float = 0.0369
    eds_path: str | None = None
    transmissions: Mapping[str, Transmission] = field(default_factory=_default_transmissions)

    def __post_init__(self) -> None:
        if not self.interface or not isinstance(self.interface, str):
            raise ConfigError("can.interface: give a python-can interface name, e.g. socketcan")
        if self.bitrate not in BITRATES:
            raise ConfigError(
                f"can.bitrate = {self.bitrate}: allowed values are "
                f"{', '.join(str(b) for b in BITRATES)}"
            )
        if self.profile not in PROFILES:
            raise ConfigError(
                f"can.profile = {self.profile!r}: allowed values are {', '.join(PROFILES)}"
            )
        ids = dict(self.node_ids)
        unknown = sorted(set(ids) - set(JOINTS))
        if unknown:
            raise ConfigError(
                f"can.node_ids.{unknown[0]}: unknown joint; allowed: {', '.join(JOINTS)}"
            )
        for joint, node_id in ids.items():
            if not (1 <= int(node_id) <= 127):
                raise ConfigError(f"can.node_ids.{joint} = {node_id}: allowed range is 1-127")
        if len(set(ids.values())) != len(ids):
            raise ConfigError(f"can.node_ids = {ids}: every drive needs its own node id")
        if not (1 <= self.host_node_id <= 127) or self.host_node_id in ids.values():
            raise ConfigError(
                f"can.host_node_id = {self.host_node_id}: allowed range is 1-127, "
                "different from every drive's node id"
            )
        for name in (
            "host_heartbeat_ms",
            "host_heartbeat_timeout_ms",
            "drive_heartbeat_ms",
            "drive_heartbeat_timeout_ms",
        ):
            value = getattr(self, name)
            if not (1 <= value <= 65535):
                raise ConfigError(f"can.{name} = {value}: allowed range is 1-65535 ms")
        if self.host_heartbeat_timeout_ms <= self.host_heartbeat_ms:
            raise ConfigError(
                f"can.host_heartbeat_timeout_ms = {self.host_heartbeat_timeout_ms}: must exceed "
                f"can.host_heartbeat_ms = {self.host_heartbeat_ms}"
            )
        if self.drive_heartbeat_timeout_ms <= self.drive_heartbeat_ms:
            raise ConfigError(
                f"can.drive_heartbeat_timeout_ms = {self.drive_heartbeat_timeout_ms}: must "
                f"exceed can.drive_heartbeat_ms = {self.drive_heartbeat_ms}"
            )
        if self.abort_connection_option not in ABORT_CONNECTION_OPTIONS:
            raise ConfigError(
                f"can.abort_connection_option = {self.abort_connection_option}: allowed values "
                f"are {', '.join(f'{k} ({v})' for k, v in ABORT_CONNECTION_OPTIONS.items())}"
            )
        for name in ("boot_timeout_s", "sdo_timeout_s"):
            value = getattr(self, name)
            if not (0.001 <= value <= 60.0):
                raise ConfigError(f"can.{name} = {value}: allowed range is 0.001-60 s")
        if self.tpdo_timeout_s is not None and not (0.0001 <= self.tpdo_timeout_s <= 10.0):
            raise ConfigError(
                f"can.tpdo_timeout_s = {self.tpdo_timeout_s}: allowed range is 0.0001-10 s"
            )
        if not (0.001 <= self.torque_constant_nm_per_a <= 10.0):
            raise ConfigError(
                f"can.torque_constant_nm_per_a = {self.torque_constant_nm_per_a}: allowed "
                "range is 0.001-10"
            )
        transmissions = {**_default_transmissions(), **dict(self.transmissions)}
        unknown = sorted(set(transmissions) - set(JOINTS))
        if unknown:
            raise ConfigError(
                f"can.transmissions.{unknown[0]}: unknown joint; allowed: {', '.join(JOINTS)}"
            )
        object.__setattr__(self, "node_ids", ids)
        object.__setattr__(self, "transmissions", transmissions)

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> CanSettings:
        """Settings from keyword options (a settings file, CLI flags, ``make_plant``).

        Raises:
            ConfigError: an unknown option or a bad value.
        """
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ConfigError(f"can.{unknown[0]}: unknown setting; allowed: {', '.join(allowed)}")
        return cls(**dict(options))

    def replace(self, **changes: Any) -> CanSettings:
        """A copy with ``changes`` applied (validated again)."""
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        return CanSettings.from_options({**current, **changes})

    def tpdo_timeout_for(self, dt_s: float) -> float:
        """How long the host waits for a SYNC's TxPDOs at control period ``dt_s``."""
        return self.tpdo_timeout_s if self.tpdo_timeout_s is not None else 0.6 * dt_s
