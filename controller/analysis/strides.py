"""Strides of a recorded trial: heel strikes, the strides kept, and each stride resampled to
0-100 % of the gait cycle.

A stride runs from one heel strike of the analysed leg to the next. Heel strikes come from
the trial's events (force plates, foot switches) when it has them, else from its hip angle
with the offline phase tracker (:func:`controller.phase.tracking.track_phase`). As in seed
002 §3.3 the first and last N strides of each trial are discarded (the walker speeding up
and slowing down); strides outside :data:`~controller.phase.events.STRIDE_TIME_BOUNDS_S`
(a missed or doubled event) are rejected and counted. Each stride kept is resampled, by
linear interpolation, at :data:`CYCLE_PCT`: 101 points, 0 % and 100 % being its two heel
strikes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.phase.events import STRIDE_TIME_BOUNDS_S
from controller.phase.tracking import track_phase
from controller.phase.trials import check_samples

CYCLE_POINTS = 101
CYCLE_PCT = np.linspace(0.0, 100.0, CYCLE_POINTS)
"""The gait-cycle grid every stride is resampled to, % (0 = heel strike)."""
SEED_DISCARD_STRIDES = 20
"""First and last strides of each trial left out (seed 002 §3.3)."""
DETECTION_RATE_HZ = 200.0
"""Hip angles sampled faster are thinned to about this rate before heel-strike detection:
the tracker filters at 6 Hz, and a 2-minute trial at 2 kHz would take seconds per pass."""


@dataclass(frozen=True, slots=True)
class StrideSelection:
    """The strides of one trial and what became of them.

    Attributes:
        bounds_s: (start, end) of each stride kept, s.
        found: complete strides in the recording (between two heel strikes inside it).
        discarded: strides left out at the start and end (N each, or all when fewer).
        rejected: strides (after the discard) outside the stride-time bounds.
    """

    bounds_s: tuple[tuple[float, float], ...]
    found: int
    discarded: int
    rejected: int

    @property
    def kept(self) -> int:
        """Strides kept for the profiles."""
        return len(self.bounds_s)


def heel_strikes_from_hip(t_s: ArrayLike, hip_deg: ArrayLike) -> tuple[float, ...]:
    """Heel strikes (s) of a recorded trial from its hip flexion angle (degrees), offline.

    Raises:
        DataError: fewer than 10 samples, non-finite values or non-uniform time.
    """
    t, y, dt_s = check_samples(t_s, hip_deg)
    step = max(1, math.floor(1.0 / (dt_s * DETECTION_RATE_HZ)))
    return track_phase(t[::step], y[::step], mode="offline").heel_strikes_s


def select_strides(
    heel_strikes_s: ArrayLike, t_start_s: float, t_end_s: float, discard: int
) -> StrideSelection:
    """The strides between consecutive heel strikes inside ``[t_start_s, t_end_s]``, less the
    first and last ``discard``, less those outside the stride-time bounds.

    Raises:
        ConfigError: a negative ``discard``.
    """
    if discard < 0:
        raise ConfigError(f"discard_strides = {discard}: allowed range is >= 0")
    hs = np.sort(np.asarray(heel_strikes_s, dtype=float))
    hs = hs[(hs >= t_start_s) & (hs <= t_end_s)]
    pairs = list(zip(hs[:-1].tolist(), hs[1:].tolist(), strict=True))
    found = len(pairs)
    middle = pairs[discard : found - discard] if found > 2 * discard else []
    low, high = STRIDE_TIME_BOUNDS_S
    kept = tuple((a, b) for a, b in middle if low <= b - a <= high)
    return StrideSelection(kept, found, found - len(middle), len(middle) - len(kept))


def resample_strides(
    t_s: ArrayLike,
    values: ArrayLike,
    bounds_s: tuple[tuple[float, float], ...],
    *,
    closed: bool = False,
) -> NDArray[np.float64]:
    """Each stride of a signal at the 101 points of :data:`CYCLE_PCT`: shape (strides, 101).

    Args:
        t_s: sample times, s, increasing. values: the signal at those times.
        bounds_s: (start, end) of each stride, s, inside the samples.
        closed: the stride's samples cover ``[start, end)`` only and the cycle closes on
            itself: its 100 % point is its own 0 % value (time-normalised strides, each
            stored without the next heel strike).
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(values, dtype=float)
    out = np.empty((len(bounds_s), CYCLE_POINTS))
    for k, (start, end) in enumerate(bounds_s):
        at = start + CYCLE_PCT / 100.0 * (end - start)
        if closed:
            inside = (t >= start) & (t < end)
            ts, ys = t[inside], y[inside]
            out[k] = np.interp(at, np.r_[ts, end], np.r_[ys, ys[0]])
        else:
            out[k] = np.interp(at, t, y)
    return out
