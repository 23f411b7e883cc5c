"""Drive profiles: which objects carry torque, in which unit, for each supported drive.

* **EPOS4** runs cyclic synchronous torque (CiA 402 mode 10). Target torque 0x6071 and torque
  actual 0x6077 are INT16 in per mille of the motor rated torque 0x6076, which an EPOS4 gives
  in micro-newton-metres (not the milli-newton-metres of CiA 402).
* **EPOS2** has no cyclic synchronous modes: torque is maxon's *current mode* (0x6060 = -3)
  with the setpoint 0x2030 and current actual 0x6078, both INT16 in mA; the host turns
  current into torque with the motor's torque constant.

Both share position actual 0x6064 (increments) and velocity actual 0x606C (rpm).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from controller.errors import ConfigError

MODE_NAMES: dict[int, str] = {
    0: "NO MODE",
    1: "PROFILED POSITION",
    3: "PROFILED VELOCITY",
    4: "PROFILED TORQUE",
    6: "HOMING",
    7: "INTERPOLATED POSITION",
    8: "CYCLIC SYNCHRONOUS POSITION",
    9: "CYCLIC SYNCHRONOUS VELOCITY",
    10: "CYCLIC SYNCHRONOUS TORQUE",
    -3: "CURRENT (maxon)",
}

# Bits of 0x6502 "supported drive modes" (CiA 402: bit n-1 for mode n; bits 16+ are the
# manufacturer's). The EPOS2 bits are what our EPOS2 emulator reports; read your drive's.
_MODE_BITS: dict[int, str] = {
    0: "PROFILED POSITION",
    1: "VELOCITY",
    2: "PROFILED VELOCITY",
    3: "PROFILED TORQUE",
    5: "HOMING",
    6: "INTERPOLATED POSITION",
    7: "CYCLIC SYNCHRONOUS POSITION",
    8: "CYCLIC SYNCHRONOUS VELOCITY",
    9: "CYCLIC SYNCHRONOUS TORQUE",
    16: "POSITION (maxon)",
    17: "VELOCITY (maxon)",
    18: "CURRENT (maxon)",
}


def decode_supported_modes(bits: int) -> list[str]:
    """Names of the modes set in 0x6502, in bit order (unknown bits as ``bit N``)."""
    return [_MODE_BITS.get(b, f"bit {b}") for b in range(32) if bits >> b & 1]


@dataclass(frozen=True, slots=True)
class DriveProfile:
    """The objects one drive family uses for torque control.

    Attributes:
        name: ``epos4`` or ``epos2``.
        device_name: what 0x1008 reads on that drive.
        mode: value written to 0x6060.
        target_index: object of the torque setpoint (INT16).
        actual_index: object of the measured torque or current (INT16).
        target_limit: largest setpoint magnitude the profile accepts (INT16 units).
        eds_file: the project's minimal EDS of the drive.
    """

    name: str
    device_name: str
    mode: int
    target_index: int
    actual_index: int
    target_limit: int
    eds_file: str

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.mode]

    def eds_path(self) -> Path:
        """Path of the project's minimal EDS for this drive."""
        return Path(str(resources.files("controller.hardware") / "eds" / self.eds_file))


EPOS4 = DriveProfile(
    name="epos4",
    device_name="EPOS4",
    mode=10,
    target_index=0x6071,
    actual_index=0x6077,
    target_limit=2000,  # per mille, the limit of a maxon-generated EPOS4 DCF
    eds_file="epos4_minimal.eds",
)
EPOS2 = DriveProfile(
    name="epos2",
    device_name="EPOS2",
    mode=-3,
    target_index=0x2030,
    actual_index=0x6078,
    target_limit=32767,  # mA; the drive's own current limit (0x6410) applies first
    eds_file="epos2_minimal.eds",
)
DRIVE_PROFILES: dict[str, DriveProfile] = {p.name: p for p in (EPOS4, EPOS2)}


def drive_profile(name: str) -> DriveProfile:
    """The profile called ``name``.

    Raises:
        ConfigError: an unknown profile.
    """
    try:
        return DRIVE_PROFILES[name]
    except KeyError as err:
        raise ConfigError(
            f"can.profile = {name!r}: allowed values are {', '.join(DRIVE_PROFILES)}"
        ) from err
