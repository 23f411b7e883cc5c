"""Segment parameters of the swing leg from body mass and height, plus the exoskeleton's links.

Human segments follow Winter's anthropometric tables (D. A. Winter, *Biomechanics and Motor
Control of Human Movement*, 4th ed., Wiley 2009, Table 4.1 and Fig. 4.1, after Dempster and
Drillis & Contini):

=========  =============  ===============  ===================  ==================
segment    mass / body    length / height  COM from proximal    radius of gyration
=========  =============  ===============  ===================  ==================
thigh      0.100          0.245            0.433                0.323 (about COM)
shank      0.0465         0.246            0.433                0.302 (about COM)
foot       0.0145         0.152            0.500                0.475 (about COM)
=========  =============  ===============  ===================  ==================

The foot is modelled, as in seed 002 Appendix A, as a link along the ankle-to-toe line with
its centre of mass on that line; its length is Winter's foot length (a simplification: the
heel behind the ankle is folded into the link).

Each exoskeleton link is a uniform bar along its segment, with its mass at mid-length, and is
added to the segment (parallel-axis theorem). The seed's exoskeleton weighs about 11.6 kg for
both legs without actuators (seed 002 §3.2): the defaults give one leg about 4 kg of links.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError

HEIGHT_RANGE_M = (1.65, 1.90)
"""Heights the exoskeleton fits (seed 002 §3.1)."""

MASS_RANGE_KG = (35.0, 150.0)
"""Body masses we accept: the exoskeleton is rated for adults; outside this the tables mislead."""

GRAVITY_M_S2 = 9.81

# Winter (2009) Table 4.1 / Fig. 4.1, in the order thigh, shank, foot.
_MASS_FRACTION = np.array([0.100, 0.0465, 0.0145])
_LENGTH_FRACTION = np.array([0.245, 0.246, 0.152])
_COM_FRACTION = np.array([0.433, 0.433, 0.500])
_GYRATION_FRACTION = np.array([0.323, 0.302, 0.475])


@dataclass(frozen=True, slots=True)
class Subject:
    """The person in the exoskeleton.

    Raises:
        ConfigError: height outside the exoskeleton's 1.65-1.90 m or mass outside 35-150 kg.
    """

    mass_kg: float = 85.0
    height_m: float = 1.77

    def __post_init__(self) -> None:
        lo, hi = HEIGHT_RANGE_M
        if not (lo <= self.height_m <= hi):
            raise ConfigError(
                f"subject.height_m = {self.height_m}: the exoskeleton fits subjects of "
                f"{lo:.2f}-{hi:.2f} m"
            )
        lo, hi = MASS_RANGE_KG
        if not (lo <= self.mass_kg <= hi):
            raise ConfigError(
                f"subject.mass_kg = {self.mass_kg}: allowed range is {lo:g}-{hi:g} kg"
            )


@dataclass(frozen=True, slots=True)
class ExoskeletonLinks:
    """Masses of the exoskeleton's links on one leg, in kg (thigh, shank, foot plate).

    Raises:
        ConfigError: a negative or implausibly large (> 10 kg) link mass.
    """

    thigh_kg: float = 2.0
    shank_kg: float = 1.5
    foot_kg: float = 0.5

    def __post_init__(self) -> None:
        for name in ("thigh_kg", "shank_kg", "foot_kg"):
            value = getattr(self, name)
            if not (0.0 <= value <= 10.0):
                raise ConfigError(f"exoskeleton.{name} = {value}: allowed range is 0-10 kg")

    def as_array(self) -> NDArray[np.float64]:
        return np.array([self.thigh_kg, self.shank_kg, self.foot_kg])


@dataclass(frozen=True, slots=True)
class LegParameters:
    """Lumped parameters of the three links, the inputs of the Appendix A matrices.

    All arrays are ordered thigh, shank, foot. ``inertia_kg_m2`` is about each link's own
    centre of mass (Appendix A's ``I_i``).
    """

    mass_kg: NDArray[np.float64]
    length_m: NDArray[np.float64]
    com_m: NDArray[np.float64]
    inertia_kg_m2: NDArray[np.float64]
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        for name in ("mass_kg", "length_m", "com_m", "inertia_kg_m2"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise ConfigError(f"leg.{name} must be three positive finite numbers, got {value}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)


def human_segments(subject: Subject) -> LegParameters:
    """Winter's segments for ``subject``, without any exoskeleton."""
    mass = _MASS_FRACTION * subject.mass_kg
    length = _LENGTH_FRACTION * subject.height_m
    com = _COM_FRACTION * length
    inertia = mass * (_GYRATION_FRACTION * length) ** 2
    return LegParameters(mass, length, com, inertia)


def leg_parameters(
    subject: Subject,
    links: ExoskeletonLinks | None = None,
    worn: tuple[bool, bool, bool] = (True,) * 3,
) -> LegParameters:
    """Human segments plus the exoskeleton links that are worn.

    Args:
        subject: body mass and height.
        links: exoskeleton link masses; ``None`` for the bare leg.
        worn: which segment carries an exoskeleton link (thigh, shank, foot).
    """
    human = human_segments(subject)
    if links is None:
        return human
    exo_mass = links.as_array() * np.asarray(worn, dtype=float)
    mass = human.mass_kg + exo_mass
    exo_com = human.length_m / 2.0
    com = (human.mass_kg * human.com_m + exo_mass * exo_com) / mass
    exo_inertia = exo_mass * human.length_m**2 / 12.0
    inertia = (
        human.inertia_kg_m2
        + human.mass_kg * (human.com_m - com) ** 2
        + exo_inertia
        + exo_mass * (exo_com - com) ** 2
    )
    return LegParameters(mass, human.length_m.copy(), com, inertia)
