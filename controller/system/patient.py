"""The simulated patient: an impedance controller per joint and swing sub-phase.

    tau_user,i = K_user,i (q_d,i - q_i) - B_user,i q'_i                       (seed 002 §4.2, eq. 4.30)

Stiffness per joint and sub-phase is either a fixed number or a ``[low, high]`` range from
which a value is drawn uniformly at the start of every step (seed 002 §5.2, Table 6).

Presets (stiffness N m/rad, sub-phase 1 / sub-phase 2):

* ``severe``, ``moderate``, ``mild``: seed 002 Table 6.
* ``healthy``: one level above ``mild`` (hip [180, 210] / [140, 170], knee [120, 140] /
  [80, 100], ankle [60, 70] / [40, 50]); its knee and ankle ranges contain the seed's simulated
  subject of Tables 2-5 (knee 120 / 80, ankle 60 / 40). Our choice; the seed names no healthy
  stiffness for the hip.
* ``foot-drop``: seed 002 §5.1.3 / Table 4: knee 120 / 80, ankle 0 / 0, hip as ``healthy``.

Damping, the same for every preset (our choice, from the seed's own numbers): hip 10, knee 5,
ankle 1 N m s/rad (Tables 2-5 use knee 5 and ankle 1; Table 7 estimates the hip at about 10).

Participation ``passive``: at every joint the exoskeleton *actuates* the patient's stiffness
is zero and the damping drops to the viscosity of relaxed tissue (``passive_damping_nms_per_rad``,
default 0.5 N m s/rad, our choice: a relaxed leg swings almost freely, while the 1-10 N m s/rad
above are active muscle). Joints the exoskeleton does not actuate keep the patient's own
control. This is the seed's experiment (§7): the subject let the knee be moved during swing
but still walked.

A **schedule** lets the patient change within a session (one who recovers, or tires): a list
of :class:`ScheduledChange`, each from a step on, with a preset's impedances and a
participation; :meth:`Patient.at_step` gives the patient in force at a step. Before the first
change the patient is the one the schedule belongs to.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.impedance import impedance_torque

Range = tuple[float, float]
"""A closed interval ``(low, high)``; a fixed value is ``(v, v)``."""

STIFFNESS_MAX_NM_PER_RAD = 1000.0
DAMPING_MAX_NMS_PER_RAD = 100.0


class Participation(StrEnum):
    ACTIVE = "active"
    PASSIVE = "passive"


@dataclass(frozen=True, slots=True)
class JointImpedance:
    """Stiffness and damping ranges of one joint, for sub-phase 1 and sub-phase 2.

    Raises:
        ConfigError: a negative value, a value above the allowed maximum or low > high.
    """

    stiffness_nm_per_rad: tuple[Range, Range]
    damping_nms_per_rad: tuple[Range, Range]

    def validate(self, joint: str) -> None:
        for name, ranges, top in (
            ("stiffness_nm_per_rad", self.stiffness_nm_per_rad, STIFFNESS_MAX_NM_PER_RAD),
            ("damping_nms_per_rad", self.damping_nms_per_rad, DAMPING_MAX_NMS_PER_RAD),
        ):
            for phase, (low, high) in enumerate(ranges, start=1):
                where = f"patient.{joint}.{name}[sub-phase {phase}]"
                if not (np.isfinite(low) and np.isfinite(high)):
                    raise ConfigError(f"{where} = [{low}, {high}]: values must be finite")
                if low > high:
                    raise ConfigError(f"{where} = [{low}, {high}]: low must not exceed high")
                if low < 0.0 or high > top:
                    raise ConfigError(f"{where} = [{low}, {high}]: allowed range is 0-{top:g}")


def _fixed(v: float) -> Range:
    return (v, v)


_DAMPING = {"hip": 10.0, "knee": 5.0, "ankle": 1.0}


def _preset(stiffness: Mapping[str, tuple[Range, Range]]) -> dict[str, JointImpedance]:
    return {
        joint: JointImpedance(
            stiffness_nm_per_rad=stiffness[joint],
            damping_nms_per_rad=(_fixed(_DAMPING[joint]), _fixed(_DAMPING[joint])),
        )
        for joint in JOINTS
    }


_HEALTHY = {
    "hip": ((180.0, 210.0), (140.0, 170.0)),
    "knee": ((120.0, 140.0), (80.0, 100.0)),
    "ankle": ((60.0, 70.0), (40.0, 50.0)),
}

PRESETS: dict[str, dict[str, JointImpedance]] = {
    "healthy": _preset(_HEALTHY),
    "mild": _preset(
        {
            "hip": ((150.0, 180.0), (110.0, 140.0)),
            "knee": ((100.0, 120.0), (70.0, 90.0)),
            "ankle": ((50.0, 60.0), (30.0, 40.0)),
        }
    ),
    "moderate": _preset(
        {
            "hip": ((120.0, 150.0), (80.0, 110.0)),
            "knee": ((80.0, 150.0), (50.0, 70.0)),
            "ankle": ((40.0, 50.0), (20.0, 30.0)),
        }
    ),
    "severe": _preset(
        {
            "hip": ((90.0, 120.0), (50.0, 80.0)),
            "knee": ((60.0, 80.0), (30.0, 50.0)),
            "ankle": ((30.0, 40.0), (10.0, 20.0)),
        }
    ),
    "foot-drop": _preset(
        {
            "hip": _HEALTHY["hip"],
            "knee": (_fixed(120.0), _fixed(80.0)),
            "ankle": (_fixed(0.0), _fixed(0.0)),
        }
    ),
}
DEFAULT_PRESET = "moderate"


def preset(name: str) -> dict[str, JointImpedance]:
    """The joint impedances of a named preset.

    Raises:
        ConfigError: an unknown preset name.
    """
    try:
        return PRESETS[name]
    except KeyError as err:
        raise ConfigError(f"preset = {name!r}: allowed values are {', '.join(PRESETS)}") from err


@dataclass(frozen=True, slots=True)
class StepImpedance:
    """The impedance the patient uses during one step: arrays of shape (3 joints, 2 sub-phases)."""

    stiffness_nm_per_rad: NDArray[np.float64]
    damping_nms_per_rad: NDArray[np.float64]

    def torque(
        self,
        subphase: int,
        q_rad: NDArray[np.float64],
        qd_rad_s: NDArray[np.float64],
        q_desired_rad: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The patient's joint torques (N m, model convention) in sub-phase 1 or 2."""
        col = subphase - 1
        return impedance_torque(
            self.stiffness_nm_per_rad[:, col],
            self.damping_nms_per_rad[:, col],
            q_desired_rad,
            q_rad,
            qd_rad_s,
        )


MAX_SCHEDULE_STEP = 100_000


@dataclass(frozen=True, slots=True)
class ScheduledChange:
    """From step ``from_step`` on (0-based), the patient walks as ``preset`` (its impedances)
    with ``participation``."""

    from_step: int
    preset: str
    participation: Participation = Participation.ACTIVE

    def __post_init__(self) -> None:
        if isinstance(self.from_step, bool) or not isinstance(self.from_step, int):
            raise ConfigError(
                f"patient.schedule.from_step = {self.from_step!r}: must be an integer"
            )
        if not (0 <= self.from_step <= MAX_SCHEDULE_STEP):
            raise ConfigError(
                f"patient.schedule.from_step = {self.from_step}: allowed range is "
                f"0-{MAX_SCHEDULE_STEP}"
            )
        preset(self.preset)  # an unknown name is refused here, naming the allowed ones
        try:
            object.__setattr__(self, "participation", Participation(self.participation))
        except ValueError:
            raise ConfigError(
                f"patient.schedule.participation = {self.participation!r}: allowed values are "
                "active, passive"
            ) from None


@dataclass(frozen=True, slots=True)
class Patient:
    """The impedance ranges of every joint and the participation level (and, optionally, a
    schedule of changes within the session)."""

    joints: Mapping[str, JointImpedance]
    participation: Participation = Participation.ACTIVE
    passive_damping_nms_per_rad: float = 0.5
    schedule: tuple[ScheduledChange, ...] = ()

    def __post_init__(self) -> None:
        unknown = set(self.joints) - set(JOINTS)
        if unknown:
            raise ConfigError(
                f"patient: unknown joint(s) {', '.join(sorted(unknown))}; allowed: {', '.join(JOINTS)}"
            )
        missing = set(JOINTS) - set(self.joints)
        if missing:
            raise ConfigError(f"patient: no impedance for joint(s) {', '.join(sorted(missing))}")
        for joint, imp in self.joints.items():
            imp.validate(joint)
        if not (0.0 <= self.passive_damping_nms_per_rad <= DAMPING_MAX_NMS_PER_RAD):
            raise ConfigError(
                f"patient.passive_damping_nms_per_rad = {self.passive_damping_nms_per_rad}: "
                f"allowed range is 0-{DAMPING_MAX_NMS_PER_RAD:g}"
            )
        object.__setattr__(self, "participation", Participation(self.participation))
        object.__setattr__(self, "schedule", tuple(self.schedule))
        for i, (before, after) in enumerate(itertools.pairwise(self.schedule), start=1):
            if after.from_step <= before.from_step:
                raise ConfigError(
                    f"patient.schedule[{i}].from_step = {after.from_step}: must be greater than "
                    f"the previous entry's ({before.from_step})"
                )

    def at_step(self, step: int) -> Patient:
        """The patient in force at step ``step`` (0-based): the last scheduled change at or
        before it, or this patient before any."""
        current: ScheduledChange | None = None
        for change in self.schedule:
            if change.from_step <= step:
                current = change
        if current is None:
            return self if not self.schedule else dataclasses.replace(self, schedule=())
        return Patient(
            preset(current.preset), current.participation, self.passive_damping_nms_per_rad
        )

    @classmethod
    def from_preset(
        cls,
        name: str = DEFAULT_PRESET,
        participation: Participation | str = Participation.ACTIVE,
        overrides: Mapping[str, JointImpedance] | None = None,
        passive_damping_nms_per_rad: float = 0.5,
        schedule: Sequence[ScheduledChange] = (),
    ) -> Patient:
        """A preset, with some joints replaced by explicit impedances (and a schedule)."""
        joints = dict(preset(name))
        if overrides:
            joints.update(overrides)
        return cls(
            joints, Participation(participation), passive_damping_nms_per_rad, tuple(schedule)
        )

    def draw(
        self, rng: np.random.Generator, actuated: Sequence[bool] | NDArray[np.bool_]
    ) -> StepImpedance:
        """Draw the impedance of one step; ``actuated`` marks the joints the robot drives."""
        low_k = np.array([[r[0] for r in self.joints[j].stiffness_nm_per_rad] for j in JOINTS])
        high_k = np.array([[r[1] for r in self.joints[j].stiffness_nm_per_rad] for j in JOINTS])
        low_b = np.array([[r[0] for r in self.joints[j].damping_nms_per_rad] for j in JOINTS])
        high_b = np.array([[r[1] for r in self.joints[j].damping_nms_per_rad] for j in JOINTS])
        stiffness = rng.uniform(low_k, high_k)
        damping = rng.uniform(low_b, high_b)
        if self.participation is Participation.PASSIVE:
            relaxed = np.asarray(actuated, dtype=bool)
            stiffness[relaxed, :] = 0.0
            damping[relaxed, :] = np.minimum(damping[relaxed, :], self.passive_damping_nms_per_rad)
        return StepImpedance(stiffness, damping)
