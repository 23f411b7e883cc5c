"""Causal signal filters for the measured joint signals."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError


class VelocityFilter:
    """Joint velocity from sampled angles: backward difference through a first-order low-pass.

    ``v[k] = a v[k-1] + (1 - a) (q[k] - q[k-1]) / dt`` with ``a = exp(-2 pi f_c dt)``. Causal and
    one sample of memory, so it runs in the 200 Hz loop and on the hardware the same way; the
    price is a lag of about ``1 / (2 pi f_c)`` s.
    """

    __slots__ = ("_a", "_dt_s", "_q_prev", "_v")

    def __init__(self, cutoff_hz: float, dt_s: float, n: int = 3) -> None:
        if not (0.0 < cutoff_hz < 0.5 / dt_s):
            raise ConfigError(
                f"sensors.velocity_cutoff_hz = {cutoff_hz}: allowed range is 0 < f_c < "
                f"{0.5 / dt_s:g} Hz (the Nyquist frequency of the loop)"
            )
        self._a = math.exp(-2.0 * math.pi * cutoff_hz * dt_s)
        self._dt_s = dt_s
        self._q_prev = np.zeros(n)
        self._v = np.zeros(n)

    def reset(self, q_rad: NDArray[np.float64], qd_rad_s: NDArray[np.float64]) -> None:
        """Start from a known state (the filter has been running before this sample)."""
        self._q_prev = np.array(q_rad, dtype=float)
        self._v = np.array(qd_rad_s, dtype=float)

    def update(self, q_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """Feed one sample of angles; returns the filtered velocity (rad/s)."""
        raw = (q_rad - self._q_prev) / self._dt_s
        self._v = self._a * self._v + (1.0 - self._a) * raw
        self._q_prev = np.array(q_rad, dtype=float)
        return self._v.copy()
