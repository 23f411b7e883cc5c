"""Encoders of the passive joints: a small interface the CAN plant reads once per tick.

The seed's exoskeleton read AksIM absolute encoders on hip and ankle over SPI (seed 002
§6.2). The plant needs only ``read() -> (angle, velocity)`` in the model convention, so an
encoder is anything with that method: :class:`AbsoluteEncoder` turns raw counts (from an SPI
transfer the user wires in) into both, and the drive emulator provides simulated ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from controller.errors import ConfigError
from controller.sim.filters import VelocityFilter


@runtime_checkable
class JointEncoder(Protocol):
    """One passive joint's angle sensor."""

    def read(self) -> tuple[float, float]:
        """(angle rad, velocity rad/s), model convention, sampled now.

        Raises:
            PlantError: the sensor did not answer.
        """
        ...


class AbsoluteEncoder:
    """An absolute angle encoder read as raw counts; velocity from a causal filter.

    Args:
        read_counts: one transfer from the device (e.g. an SPI read of an AksIM), counts.
        counts_per_rev: resolution (2**19 for a 19-bit AksIM-2).
        dt_s: the loop period the encoder is read at, s.
        direction: +1 if counts grow with the model angle, else -1.
        offset_rad: model angle at count 0, rad.
        velocity_cutoff_hz: cutoff of the velocity filter (:class:`VelocityFilter`).
    """

    def __init__(
        self,
        read_counts: Callable[[], int],
        counts_per_rev: int,
        dt_s: float,
        *,
        direction: int = 1,
        offset_rad: float = 0.0,
        velocity_cutoff_hz: float = 25.0,
    ) -> None:
        if not (2 <= counts_per_rev <= 2**32):
            raise ConfigError(
                f"encoder.counts_per_rev = {counts_per_rev}: allowed range is 2-4294967296"
            )
        if direction not in (1, -1):
            raise ConfigError(f"encoder.direction = {direction}: allowed values are 1, -1")
        self._read_counts = read_counts
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self._direction = direction
        self._offset_rad = offset_rad
        self._filter = VelocityFilter(velocity_cutoff_hz, dt_s, n=1)
        self._first = True

    def read(self) -> tuple[float, float]:
        q = self._offset_rad + self._direction * self._read_counts() * self._rad_per_count
        q_arr = np.array([q])
        if self._first:
            self._filter.reset(q_arr, np.zeros(1))
            self._first = False
            return q, 0.0
        return q, float(self._filter.update(q_arr)[0])
