"""Range checks for validated parameter dataclasses: one wording of the error everywhere.

Every message names the field (``section.name``), the value and the allowed range, so a
therapist or researcher sees at once what to change. Also the check that a controller can act
on the chosen exoskeleton at all (scenario files, the simulate CLI, the session API).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import Exoskeleton


def check_ranges(section: str, obj: Any, ranges: Mapping[str, tuple[float, float]]) -> None:
    """Check that each ``obj.<name>`` is a finite number in ``[low, high]``.

    Raises:
        ConfigError: the first field that is not a finite number or lies outside its range.
    """
    for name, (low, high) in ranges.items():
        value = getattr(obj, name)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{section}.{name} = {value!r}: must be a finite number")
        if not (low <= value <= high):
            raise ConfigError(f"{section}.{name} = {value!r}: allowed range is {low:g}-{high:g}")


def controller_joints(kind: str) -> tuple[str, ...]:
    """The joints controller ``kind`` can drive (its class's ``acts_on``; every joint when it
    names none).

    Raises:
        ConfigError: an unknown kind.
    """
    from controller.control.base import controller_class  # base's controllers import us

    return tuple(getattr(controller_class(kind), "acts_on", JOINTS))


def check_controller_acts(kind: str, exoskeleton: Exoskeleton) -> None:
    """Refuse a controller that could not act on ``exoskeleton``: none of the joints it
    drives is active there (the ``oscillator`` on a knee-only exoskeleton would apply no
    torque at all, with nothing to say so).

    Raises:
        ConfigError: naming the controller, the joints it needs and those the exoskeleton drives.
    """
    needs = controller_joints(kind)
    active = exoskeleton.active_joints
    if any(joint in active for joint in needs):
        return
    name = exoskeleton.name or "custom"
    raise ConfigError(
        f"controller.kind = {kind!r}: it drives only the {' or '.join(needs)} joint, which the "
        f"{name!r} exoskeleton does not actuate (it actuates: {', '.join(active)}); choose an "
        f"exoskeleton with an active {' or '.join(needs)} joint, or another controller"
    )
