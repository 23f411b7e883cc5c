"""The bus and the CANopen network on it, opened from settings or injected from outside.

The protocol code never creates a bus by itself unless asked to by :func:`open_bus`: a caller
may hand in any ``can.BusABC`` (python-can's ``virtual`` in tests, a vendor adapter on the
bench). :class:`CanNetwork` wraps ``canopen.Network`` so that closing it stops the notifier
quickly (``canopen`` waits up to its 1 s receive cycle otherwise) and shuts the bus down only
when it owns it.
"""

from __future__ import annotations

import logging

import can
import canopen

from controller.hardware.settings import CanSettings
from controller.runtime.plant import PlantConnectionError

LOG = logging.getLogger(__name__)

NOTIFIER_CYCLE_S = 0.05
"""Receive timeout of the notifier thread: how long closing the network may wait for it."""


def open_bus(settings: CanSettings) -> can.BusABC:
    """A python-can bus for ``settings`` (interface, channel, bit rate).

    Raises:
        PlantConnectionError: the interface cannot be opened (missing driver, no device).
    """
    try:
        return can.Bus(
            interface=settings.interface, channel=settings.channel, bitrate=settings.bitrate
        )
    except (can.CanError, OSError, ImportError, ValueError, NotImplementedError) as err:
        raise PlantConnectionError(
            f"cannot open CAN interface {settings.interface!r}, channel {settings.channel!r} "
            f"at {settings.bitrate} bit/s: {err}"
        ) from err


class CanNetwork:
    """A ``canopen.Network`` on a bus, with its notifier thread and a fast, safe close.

    Args:
        bus: the bus to use.
        owns_bus: shut the bus down on :meth:`close` (True when it was opened for us).
    """

    def __init__(self, bus: can.BusABC, *, owns_bus: bool) -> None:
        self.bus = bus
        self.owns_bus = owns_bus
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        self.network.NOTIFIER_SHUTDOWN_TIMEOUT = 1.0
        self._open = False

    @classmethod
    def from_settings(cls, settings: CanSettings, bus: can.BusABC | None = None) -> CanNetwork:
        """Use ``bus`` when given (the caller keeps it), else open one from ``settings``."""
        if bus is not None:
            return cls(bus, owns_bus=False)
        return cls(open_bus(settings), owns_bus=True)

    def connect(self) -> CanNetwork:
        """Start receiving (one notifier thread on the bus).

        Raises:
            PlantConnectionError: the bus already has a notifier, or is closed.
        """
        try:
            self.network.connect()
        except (can.CanError, ValueError, RuntimeError) as err:
            if self.owns_bus:
                self.bus.shutdown()
            raise PlantConnectionError(f"cannot listen on {self.bus.channel_info}: {err}") from err
        self._open = True
        return self

    def send(self, cob_id: int, data: bytes | bytearray | list[int]) -> None:
        """One frame.

        Raises:
            PlantConnectionError: the bus refused it (closed, bus off, queue full) or the
                receive thread has died.
        """
        try:
            self.network.send_message(cob_id, bytes(data))
        except (can.CanError, RuntimeError, OSError) as err:
            raise PlantConnectionError(f"CAN frame 0x{cob_id:03X} not sent: {err}") from err

    def send_many(self, frames: list[tuple[int, bytes]]) -> None:
        """Frames back to back, in order: in one packet on a bus that takes several at once
        (``exotutor-unix``: one wake-up of every reader instead of one per frame).

        Raises:
            PlantConnectionError: as :meth:`send`.
        """
        send_many = getattr(self.bus, "send_many", None)
        if send_many is None or len(frames) < 2:
            for cob_id, data in frames:
                self.send(cob_id, data)
            return
        msgs = [can.Message(arbitration_id=c, data=d, is_extended_id=False) for c, d in frames]
        try:
            if not self.network.bus:
                raise RuntimeError("not connected to CAN bus")
            with self.network.send_lock:
                send_many(msgs)
            self.network.check()
        except (can.CanError, RuntimeError, OSError) as err:
            ids = ", ".join(f"0x{c:03X}" for c, _ in frames)
            raise PlantConnectionError(f"CAN frames {ids} not sent: {err}") from err

    def close(self) -> None:
        """Stop the notifier and, if we own it, the bus. Idempotent."""
        if self.network.notifier is not None:
            self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
            self.network.notifier = None
        if self.owns_bus:
            self.bus.shutdown()
        self._open = False
