"""What every gait-phase estimator shares: its per-sample estimate, heel-strike detection
from a phase signal, and the checks on its inputs.

Two detectors, for the two ways a phase is produced:

* :class:`HeelStrikeDetector` — *live*, one sample at a time: a heel strike where the phase
  wraps from late swing to early stance, re-armed only after mid-swing so that jitter around
  0 % counts once. Used inside the causal estimators.
* :func:`heel_strikes_of` — *offline*, a whole phase track at once: every time the unwrapped
  phase reaches a new whole cycle, including a wrap in the first samples of a recording that
  starts in late swing (the live detector, never having seen mid-swing, cannot count it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError, DataError

TWO_PI = 2.0 * math.pi
STRIDE_TIME_BOUNDS_S = (0.4, 4.0)
"""Periods outside these (s) are not strides and are ignored by the cadence estimates."""


def check_ranges(*checks: tuple[str, float, float, float]) -> None:
    """ConfigError naming the first ``(name, value, low, high)`` outside ``low..high``."""
    for name, value, low, high in checks:
        if not low <= value <= high:  # NaN fails too
            raise ConfigError(f"{name} = {value!r}: allowed range is {low:g}-{high:g}")


def check_sample(t_s: float, hip_deg: float) -> None:
    """DataError for a non-finite time or angle: one bad sample would poison every state."""
    if not (math.isfinite(t_s) and math.isfinite(hip_deg)):
        raise DataError(f"hip sample at t = {t_s!r} s is not finite: {hip_deg!r}")


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [−π, π)."""
    return (angle + math.pi) % TWO_PI - math.pi


@dataclass(frozen=True, slots=True)
class PhaseEstimate:
    """One sample's estimate.

    Attributes:
        phase: gait phase, fraction of the cycle in [0, 1) (0 = heel strike).
        stride_time_s: current stride-time estimate, s.
        heel_strike_s: the interpolated time of a heel strike detected at this sample.
    """

    phase: float
    stride_time_s: float
    heel_strike_s: float | None = None

    @property
    def cadence_steps_per_min(self) -> float:
        """Two steps per stride."""
        return 120.0 / self.stride_time_s


class HeelStrikeDetector:
    """Live: a heel strike where the phase wraps from late swing (≥ 0.75) to early stance
    (< 0.25), time interpolated between the two samples.

    Armed again only once the phase has passed 60 %, so jitter around 0 % counts once.
    """

    __slots__ = ("_armed", "_p", "_t")

    def __init__(self) -> None:
        self._armed = False
        self._p: float | None = None
        self._t = 0.0

    def update(self, t_s: float, phase: float) -> float | None:
        """One sample (time s, phase fraction); the heel strike's time, s, when one is seen."""
        event = None
        if self._p is not None and self._armed and self._p >= 0.75 and phase < 0.25:
            frac = (1.0 - self._p) / ((1.0 - self._p) + phase)
            event = self._t + frac * (t_s - self._t)
            self._armed = False
        if 0.6 <= phase < 0.75:
            self._armed = True
        self._p, self._t = phase, t_s
        return event


def heel_strikes_of(t_s: ArrayLike, phase: ArrayLike) -> NDArray[np.float64]:
    """Offline: the times (s) at which a phase track first reaches each new whole cycle.

    The phase (fractions in [0, 1)) is unwrapped; a heel strike is the first crossing of each
    integer above every one reached before, time interpolated between the samples. A track
    that dips back across 0 % and returns (noise at heel strike) counts the heel strike
    once; a recording that starts at 90 % has its heel strike a tenth of a stride in.
    """
    t = np.asarray(t_s, dtype=float)
    turns = np.unwrap(TWO_PI * np.asarray(phase, dtype=float)) / TWO_PI
    events = []
    reached = math.floor(turns[0])
    for i in range(1, turns.size):
        whole = math.floor(turns[i])
        if whole > reached:
            target = reached + 1.0
            frac = (target - turns[i - 1]) / (turns[i] - turns[i - 1])
            events.append(t[i - 1] + frac * (t[i] - t[i - 1]))
            reached = whole
    return np.array(events)
