"""Encoders of the passive joints: a small interface the CAN plant reads once per tick.

The seed's exoskeleton read AksIM absolute encoders on hip and ankle over SPI (seed 002
§6.2). The plant needs only ``read() -> (angle, velocity)`` in the model convention, so an
encoder is anything with that method: :class:`AbsoluteEncoder` turns raw counts (from an SPI
transfer the user wires in) into both, :class:`BusEncoder` reads an encoder that reports on
the CAN bus, and the drive emulator provides simulated ones.
"""

from __future__ import annotations

import contextlib
import math
import struct
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from controller.errors import ConfigError
from controller.system.filters import VelocityFilter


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


BUS_ENCODER_FRAME = struct.Struct("<ii")
"""A bus encoder's frame: position (counts) and speed (counts/s), little-endian INT32."""


class BusEncoder:
    """A passive joint's absolute encoder that reports over CAN, one frame per SYNC.

    As a CiA 406 encoder with a synchronous TxPDO would: position and speed in counts,
    sent after each SYNC. The plant :meth:`attach` es it to its network at start, before the
    first SYNC; :meth:`read` returns the latest frame (NaN before the first one). The drive
    emulator's process emulates these for the passive joints of its simulated leg.

    Args:
        cob_id: the frame's identifier (0x180 + the encoder's node id).
        counts_per_rev: resolution.
    """

    def __init__(self, cob_id: int, counts_per_rev: int) -> None:
        self.cob_id = cob_id
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self._q = math.nan
        self._qd = math.nan
        self.frames = 0

    def attach(self, network: Any) -> None:
        """Listen on ``network`` (a ``canopen.Network``)."""
        network.subscribe(self.cob_id, self._on_frame)

    def detach(self, network: Any) -> None:
        with contextlib.suppress(KeyError, ValueError):
            network.unsubscribe(self.cob_id, self._on_frame)

    def _on_frame(self, can_id: int, data: bytearray, timestamp: float) -> None:
        counts, speed = BUS_ENCODER_FRAME.unpack_from(bytes(data).ljust(8, b"\0"))
        self._q, self._qd = counts * self._rad_per_count, speed * self._rad_per_count
        self.frames += 1

    def read(self) -> tuple[float, float]:
        return self._q, self._qd

    def encode(self, q_rad: float, qd_rad_s: float) -> bytes:
        """The frame an encoder at ``q_rad``, ``qd_rad_s`` sends (the emulator's side)."""
        return BUS_ENCODER_FRAME.pack(
            round(q_rad / self._rad_per_count), round(qd_rad_s / self._rad_per_count)
        )
