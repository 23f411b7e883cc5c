"""Range checks for validated parameter dataclasses: one wording of the error everywhere.

Every message names the field (``section.name``), the value and the allowed range, so a
therapist or researcher sees at once what to change.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from controller.errors import ConfigError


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
