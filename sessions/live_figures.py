"""The bedside figures of a running session, counted once by the server from every frame.

Steps, walking time, cadence, distance and the assistance level of a live session are the
server's own counters, not each screen's: the recorder's writer feeds every frame it stores
to one :class:`LiveFigures` (:meth:`LiveFigures.take`), and the telemetry socket and the live
status read its :meth:`LiveFigures.snapshot`. A screen opened late, a second screen and a
reload all show the same numbers, with the definitions of the end-of-session summary
(:mod:`sessions.outcomes`):

* **steps**: heel strikes of both legs. The frames' gait phase is followed as it advances
  (unwrapped, modulo 1): the assisted leg strikes at phase 0 (≡ 1), the other leg at 0.5.
  With ``schedule = "gait"`` the phase walks the whole cycle; with the seed's
  ``schedule = "swing"`` it jumps from heel strike to the next toe-off, and that jump is
  counted as the stance it stands for (two steps per swing, as the summary counts them);
* **walking time**: loop time from the first frame to the last, one period included
  (pauses count: the gait goes on, the robot transparent);
* **cadence**: steps per minute of walking time, from 5 s of walking on (earlier it is
  too coarse to read); **distance**: the treadmill's, speed × walking time;
* **assistance**: the robot's mean stiffness at the actuated joints over the swing ticks so
  far, as a share of the controller's ceiling (``assistance_pct``, the summary's assistance
  level), and the level the joints get now (``assistance_now_pct``: the latest swing tick's,
  held through the stance, where the robot is transparent by design; 0 while the session
  is paused or stopped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.model.conventions import JOINTS
from controller.runtime.telemetry import PACKED_COLUMNS

_T = PACKED_COLUMNS.index("t_s")
_PHASE = PACKED_COLUMNS.index("phase")
_SUB = PACKED_COLUMNS.index("subphase")
_K = [PACKED_COLUMNS.index(f"robot_stiffness_nm_per_rad[{j}]") for j in JOINTS]

CADENCE_FROM_S = 5.0
"""Walking time before which no cadence is given, s."""


@dataclass(frozen=True, slots=True)
class _Counts:
    first_t_s: float
    last_t_s: float
    half_cycles: int  # heel strikes of both legs
    start_phase: float  # the first frame's gait phase
    unwrapped: float  # the gait phase reached, unwrapped (starts at start_phase)
    phase: float  # the last frame's gait phase
    k_sum: float
    k_ticks: int
    k_now: float | None  # the latest swing tick's mean stiffness


class LiveFigures:
    """One session's step, time, distance and assistance counters (see the module doc).

    :meth:`take` runs on one thread (the recorder's writer); :meth:`snapshot` on any: the
    counts are one immutable object, replaced whole.

    Args:
        dt_s: the loop's period, s.
        speed_kmh: the treadmill's speed (None: no distance).
        active: (3,) the actuated joints.
        ceiling_nm_per_rad: the stiffness that counts as 100 % assistance.
    """

    def __init__(
        self,
        dt_s: float,
        speed_kmh: float | None,
        active: NDArray[np.bool_],
        ceiling_nm_per_rad: float,
    ) -> None:
        self.dt_s = float(dt_s)
        self.speed_kmh = speed_kmh
        self._active = [i for i in range(3) if bool(active[i])]
        self.ceiling = float(ceiling_nm_per_rad)
        self._counts: _Counts | None = None

    def take(self, row: NDArray[np.floating]) -> None:
        """One packed telemetry frame (:data:`~controller.runtime.telemetry.PACKED_COLUMNS`)."""
        t, phase, sub = float(row[_T]), float(row[_PHASE]), int(row[_SUB])
        if not (math.isfinite(t) and math.isfinite(phase)):
            return
        c = self._counts
        k_sum, k_ticks, k_now = (0.0, 0, None) if c is None else (c.k_sum, c.k_ticks, c.k_now)
        if sub > 0 and self._active:
            k = [float(row[_K[i]]) for i in self._active]
            if all(math.isfinite(v) for v in k):
                k_now = sum(k) / len(k)
                k_sum += k_now
                k_ticks += 1
        if c is None:
            self._counts = _Counts(t, t, 0, phase, phase, phase, k_sum, k_ticks, k_now)
            return
        walked = c.unwrapped + (phase - c.phase) % 1.0  # the phase only moves forward
        # heel strikes: the multiples of 1/2 cycle passed since the first frame's phase
        strikes = math.floor(2.0 * walked + 1e-9) - math.floor(2.0 * c.start_phase + 1e-9)
        self._counts = _Counts(
            c.first_t_s, t, strikes, c.start_phase, walked, phase, k_sum, k_ticks, k_now
        )

    def snapshot(self, assisting: bool = True) -> dict[str, Any]:
        """The figures now (JSON): ``steps``, ``walking_time_s``, ``cadence_steps_per_min``,
        ``distance_m``, ``assistance_pct``, ``assistance_now_pct`` (None where not known yet)
        and ``t_s``, the loop time of the last frame counted.

        Args:
            assisting: whether the loop assists now (its status's assistance scale is not 0);
                False makes ``assistance_now_pct`` 0 at once, not at the next swing tick.
        """
        c = self._counts
        if c is None:
            return {
                "t_s": None,
                "steps": 0,
                "walking_time_s": 0.0,
                "cadence_steps_per_min": None,
                "distance_m": None if self.speed_kmh is None else 0.0,
                "assistance_pct": None,
                "assistance_now_pct": None if assisting else 0.0,
            }
        walking = c.last_t_s - c.first_t_s + self.dt_s
        cadence = 60.0 * c.half_cycles / walking if walking >= CADENCE_FROM_S else None
        distance = None if self.speed_kmh is None else self.speed_kmh / 3.6 * walking
        assistance = (
            100.0 * (c.k_sum / c.k_ticks) / self.ceiling if c.k_ticks and self.ceiling > 0 else None
        )
        now = None
        if not assisting:
            now = 0.0
        elif c.k_now is not None and self.ceiling > 0:
            now = round(100.0 * c.k_now / self.ceiling, 2)
        return {
            "t_s": round(c.last_t_s, 4),
            "steps": c.half_cycles,
            "walking_time_s": round(walking, 3),
            "cadence_steps_per_min": None if cadence is None else round(cadence, 2),
            "distance_m": None if distance is None else round(distance, 3),
            "assistance_pct": None if assistance is None else round(assistance, 2),
            "assistance_now_pct": now,
        }
