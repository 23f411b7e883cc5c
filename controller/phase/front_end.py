"""The phase-portrait estimator's front end: the hip angle and its velocity, low-passed alike.

One module of its own because two others must run exactly the same filter: the estimator on
the measured angle, and the calibration on the reference curve (so that the filter's lag and
its rounding of the curve's corners are in the calibration's map).
"""

from __future__ import annotations

import math

from controller.phase.events import TWO_PI

DEFAULT_CUTOFF_HZ = 6.0
"""Low-pass of angle and velocity: passes the first five harmonics of a 1 Hz stride."""


def front_end_lag_s(dt_s: float, cutoff_hz: float) -> float:
    """The common lag of the filtered angle and velocity, s: ``1/(2π f_c) + dt/2``."""
    return 1.0 / (TWO_PI * cutoff_hz) + 0.5 * dt_s


class FrontEnd:
    """First-order low-pass of the angle and of its backward difference.

    The angle is averaged over the last two samples so it sits half a sample back, where the
    backward difference does: angle and velocity then share one lag, :func:`front_end_lag_s`.

    Args:
        dt_s: sampling interval, s.
        cutoff_hz: corner frequency of both low-passes, Hz.
    """

    __slots__ = ("_a", "_dt_s", "_n", "_rate", "_raw_prev", "_theta", "_theta_prev")

    def __init__(self, dt_s: float, cutoff_hz: float) -> None:
        self._a = math.exp(-TWO_PI * cutoff_hz * dt_s)
        self._dt_s = dt_s
        self._n = 0
        self._theta = self._theta_prev = self._raw_prev = self._rate = 0.0

    def update(self, hip_deg: float) -> tuple[float, float]:
        """One sample in; (angle deg, velocity deg/s) out."""
        a = self._a
        if self._n == 0:
            self._theta = self._theta_prev = self._raw_prev = hip_deg
        else:
            raw_rate = (hip_deg - self._raw_prev) / self._dt_s
            self._rate = a * self._rate + (1.0 - a) * raw_rate
        self._theta_prev = self._theta
        self._theta = a * self._theta + (1.0 - a) * hip_deg
        self._raw_prev = hip_deg
        self._n += 1
        return 0.5 * (self._theta + self._theta_prev), self._rate
