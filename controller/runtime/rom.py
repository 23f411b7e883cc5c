"""Range-of-motion bands of one session, and the hysteresis of its warnings.

The supervisor (:mod:`controller.runtime.safety`) asks three questions of every present joint,
each against its own band (clinical degrees, ``low < high``):

* **warn** (low priority): has the joint left what this patient's gait covers? For an actuated
  joint that is the reference's range widened by a margin; without a reference, or where the
  installation set the joint's range explicitly (``rom_deg``), the task's range. For a passive
  joint: near its mechanical limit (or past its reference range, whichever is further out).
* **fade** (actuated joints): past the task's edge plus a margin, and never inside the warn
  band, outward torque fades to zero at the mechanical limit.
* **stop** (actuated joints): the mechanical limit, the task's edge plus the stop margin.

Kept apart from the supervisor so the bands can be computed, shown and tested on their own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.model.conventions import JOINTS
from controller.model.gait import GaitReference

Band = tuple[float, float]


def reference_range_deg(gait: GaitReference, samples: int = 1000) -> dict[str, Band]:
    """(low, high) clinical degrees per joint that the reference gait covers over a whole
    cycle (stance included: a phase estimator on hardware tracks all of it)."""
    angles = np.asarray(gait.clinical_deg(np.linspace(0.0, 1.0, samples, endpoint=False)))
    return {j: (float(angles[:, i].min()), float(angles[:, i].max())) for i, j in enumerate(JOINTS)}


@dataclass(frozen=True, slots=True)
class RomBands:
    """Per-joint (3,) edges, clinical degrees, hip/knee/ankle order."""

    warn_low: NDArray[np.float64]
    warn_high: NDArray[np.float64]
    fade_low: NDArray[np.float64]
    fade_high: NDArray[np.float64]
    stop_low: NDArray[np.float64]
    stop_high: NDArray[np.float64]

    @classmethod
    def build(
        cls,
        task_rom: Mapping[str, Band],
        active: Sequence[bool],
        *,
        fade_margin_deg: float,
        stop_margin_deg: float,
        reference: Mapping[str, Band] | None = None,
        reference_margin_deg: float = 5.0,
        passive_notice_deg: float = 5.0,
        explicit: Sequence[str] = (),
    ) -> RomBands:
        """The bands from the task's range (Table 1 or ``rom_deg``), the patient's reference
        range (None: none known) and the margins; ``explicit``: joints whose range the
        installation set (their warn band stays the task's)."""
        edges = np.zeros((6, 3))
        for i, joint in enumerate(JOINTS):
            low, high = task_rom[joint]
            stop = (low - stop_margin_deg, high + stop_margin_deg)
            ref = None if reference is None or joint in explicit else reference.get(joint)
            if ref is not None:
                ref = (ref[0] - reference_margin_deg, ref[1] + reference_margin_deg)
            if active[i]:
                warn = ref if ref is not None else (low, high)
            else:
                near = (stop[0] + passive_notice_deg, stop[1] - passive_notice_deg)
                warn = near if ref is None else (min(near[0], ref[0]), max(near[1], ref[1]))
            fade = (min(low - fade_margin_deg, warn[0]), max(high + fade_margin_deg, warn[1]))
            edges[:, i] = (*warn, *fade, *stop)
        return cls(*(edges[k].copy() for k in range(6)))

    def as_dict(self) -> dict[str, dict[str, list[float]]]:
        """The bands per joint, e.g. for a dashboard (``{"knee": {"warn": [lo, hi], ...}}``)."""
        return {
            j: {
                "warn": [float(self.warn_low[i]), float(self.warn_high[i])],
                "fade": [float(self.fade_low[i]), float(self.fade_high[i])],
                "stop": [float(self.stop_low[i]), float(self.stop_high[i])],
            }
            for i, j in enumerate(JOINTS)
        }


class WarningLatch:
    """Hysteresis of one warning per joint: it sets at once when the joint leaves its band and
    clears only after ``clear_ticks`` ticks in a row back inside by ``clear_deg``, so a joint
    that grazes the edge every step gives one notice, not one per step."""

    def __init__(self, clear_deg: float, clear_s: float, dt_s: float) -> None:
        self.clear_deg = clear_deg
        self.clear_ticks = max(1, math.ceil(clear_s / dt_s - 1e-9))
        self.active = np.zeros(3, dtype=bool)
        self._inside = np.zeros(3, dtype=np.int64)

    def update(self, joint: int, excess_deg: float) -> str | None:
        """Feed one joint's excess over its band (> 0: outside); ``"set"``/``"clear"`` when
        the warning changes, else None."""
        if not self.active[joint]:
            if excess_deg > 0.0:
                self.active[joint] = True
                self._inside[joint] = 0
                return "set"
            return None
        if excess_deg <= -self.clear_deg:
            self._inside[joint] += 1
            if self._inside[joint] >= self.clear_ticks:
                self.active[joint] = False
                return "clear"
        else:
            self._inside[joint] = 0
        return None

    def reset(self) -> None:
        self.active[:] = False
        self._inside[:] = 0
