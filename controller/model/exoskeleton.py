"""Modular exoskeleton configuration (seed 002 chapter 3) and the range-of-motion table.

Each joint of the exoskeleton is *active* (driven by an actuator under a controller),
*passive* (a spring ``K_p`` and damper ``B_p`` about the joint's clinical zero, plus an encoder)
or *absent*. The seed names four configurations; we add ``knee`` (the seed's experimental set-up,
knee active with hip and ankle passive on encoders, seed 002 §6.2) and ``full`` (all active).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.anthropometry import ExoskeletonLinks
from controller.model.conventions import JOINTS, OFFSET_RAD


class JointMode(StrEnum):
    ACTIVE = "active"
    PASSIVE = "passive"
    ABSENT = "absent"


CONFIGURATIONS: dict[str, tuple[JointMode, JointMode, JointMode]] = {
    # Seed 002 chapter 3, configurations 1-4.
    "hip": (JointMode.ACTIVE, JointMode.ABSENT, JointMode.ABSENT),
    "hip-knee": (JointMode.ACTIVE, JointMode.ACTIVE, JointMode.ABSENT),
    "knee-ankle": (JointMode.ABSENT, JointMode.ACTIVE, JointMode.ACTIVE),
    "ankle": (JointMode.ABSENT, JointMode.ABSENT, JointMode.ACTIVE),
    # The seed's experiment (§6.2): knee rSEA, hip and ankle passive with absolute encoders.
    "knee": (JointMode.PASSIVE, JointMode.ACTIVE, JointMode.PASSIVE),
    "full": (JointMode.ACTIVE, JointMode.ACTIVE, JointMode.ACTIVE),
}
DEFAULT_CONFIGURATION = "knee"

# Seed 002 Table 1: range of motion per task, degrees, clinical convention (low, high).
RANGE_OF_MOTION_DEG: dict[str, dict[str, tuple[float, float]]] = {
    "walking": {"hip": (-10.0, 25.0), "knee": (10.0, 60.0), "ankle": (-15.0, 10.0)},
    "stair-ascent": {"hip": (15.0, 70.0), "knee": (10.0, 95.0), "ankle": (-20.0, 15.0)},
    "stair-descent": {"hip": (20.0, 45.0), "knee": (15.0, 90.0), "ankle": (-25.0, 15.0)},
    "sit-to-stand": {"hip": (-10.0, 90.0), "knee": (10.0, 105.0), "ankle": (10.0, 25.0)},
}


def range_of_motion_deg(task: str) -> dict[str, tuple[float, float]]:
    """The range of motion of ``task`` (seed 002 Table 1), clinical degrees per joint.

    Raises:
        ConfigError: an unknown task.
    """
    try:
        return RANGE_OF_MOTION_DEG[task]
    except KeyError as err:
        raise ConfigError(
            f"task = {task!r}: allowed values are {', '.join(RANGE_OF_MOTION_DEG)}"
        ) from err


@dataclass(frozen=True, slots=True)
class PassiveJoint:
    """Spring and damper of a passive joint, about the joint's clinical zero.

    The defaults are a free joint with bearing friction, as the seed's encoder-only joints.
    """

    stiffness_nm_per_rad: float = 0.0
    damping_nms_per_rad: float = 0.1

    def __post_init__(self) -> None:
        if not (0.0 <= self.stiffness_nm_per_rad <= 500.0):
            raise ConfigError(
                f"exoskeleton.passive_stiffness_nm_per_rad = {self.stiffness_nm_per_rad}: "
                "allowed range is 0-500"
            )
        if not (0.0 <= self.damping_nms_per_rad <= 50.0):
            raise ConfigError(
                f"exoskeleton.passive_damping_nms_per_rad = {self.damping_nms_per_rad}: "
                "allowed range is 0-50"
            )


@dataclass(frozen=True, slots=True)
class Exoskeleton:
    """Which joints the exoskeleton has and how each one is driven."""

    modes: tuple[JointMode, JointMode, JointMode] = CONFIGURATIONS[DEFAULT_CONFIGURATION]
    passive: PassiveJoint = field(default_factory=PassiveJoint)
    links: ExoskeletonLinks = field(default_factory=ExoskeletonLinks)

    def __post_init__(self) -> None:
        modes = tuple(JointMode(m) for m in self.modes)
        if len(modes) != 3:
            raise ConfigError("exoskeleton: give a mode for each of hip, knee, ankle")
        if JointMode.ACTIVE not in modes:
            raise ConfigError(
                "exoskeleton: at least one joint must be 'active' "
                f"(got {dict(zip(JOINTS, (m.value for m in modes), strict=True))})"
            )
        object.__setattr__(self, "modes", modes)

    @classmethod
    def named(cls, name: str, **kwargs: object) -> Exoskeleton:
        """One of :data:`CONFIGURATIONS`.

        Raises:
            ConfigError: an unknown configuration name.
        """
        try:
            modes = CONFIGURATIONS[name]
        except KeyError as err:
            raise ConfigError(
                f"exoskeleton = {name!r}: allowed configurations are {', '.join(CONFIGURATIONS)}"
            ) from err
        return cls(modes=modes, **kwargs)  # type: ignore[arg-type]

    @property
    def name(self) -> str | None:
        """The preset name of these modes, or ``None`` for a custom mix."""
        for name, modes in CONFIGURATIONS.items():
            if modes == self.modes:
                return name
        return None

    @property
    def active_mask(self) -> NDArray[np.bool_]:
        return np.array([m is JointMode.ACTIVE for m in self.modes])

    @property
    def passive_mask(self) -> NDArray[np.bool_]:
        return np.array([m is JointMode.PASSIVE for m in self.modes])

    @property
    def present_mask(self) -> NDArray[np.bool_]:
        return np.array([m is not JointMode.ABSENT for m in self.modes])

    @property
    def active_joints(self) -> tuple[str, ...]:
        return tuple(j for j, m in zip(JOINTS, self.modes, strict=True) if m is JointMode.ACTIVE)

    @property
    def present_joints(self) -> tuple[str, ...]:
        return tuple(
            j for j, m in zip(JOINTS, self.modes, strict=True) if m is not JointMode.ABSENT
        )

    @property
    def worn_segments(self) -> tuple[bool, bool, bool]:
        """Which segments carry an exoskeleton link (thigh, shank, foot).

        A segment carries a link when a joint at either of its ends is present: the thigh
        for a hip or knee joint, the shank for a knee or ankle joint, the foot for an ankle.
        """
        hip, knee, ankle = self.present_mask
        return (bool(hip or knee), bool(knee or ankle), bool(ankle))

    def passive_torque(
        self, q_rad: NDArray[np.float64], qd_rad_s: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Torque of the passive joints' springs and dampers (N m, model convention)."""
        spring_rest = OFFSET_RAD  # clinical zero of each joint
        tau = -self.passive.stiffness_nm_per_rad * (q_rad - spring_rest) - (
            self.passive.damping_nms_per_rad * qd_rad_s
        )
        return np.where(self.passive_mask, tau, 0.0)
