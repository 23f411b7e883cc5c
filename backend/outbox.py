"""One telemetry socket's send queue, with a lane that jumps it: the safety state first.

Every message of a socket (frames, acks, the e-stop's answer, the end notice) goes out through
one :class:`Outbox` and one writer task, so nothing is sent twice at once and the order is
decided in one place. Three lanes, drained in this order:

* ``urgent``: a frame that changes the safety state (the e-stop's zero torque, a stop, a
  reset), and the e-stop's acknowledgement. A bedside screen must show "estop" from the frame
  that says so, not after the second of routine frames a slow client still has queued.
  Putting one drops the routine frames still waiting: they carry the state it replaces.
* ``reply``: the answers to the client's messages, in order, never dropped.
* ``frames``: routine frames, at most ``max_frames`` messages waiting; beyond that the oldest
  goes (a client that fell behind gets the newest, as the sender's own batching does).

A client that stops reading blocks only its own writer: the lanes stay bounded (replies are
bounded by the receiver's own work queue, urgent frames by how often the state changes).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, Literal

Lane = Literal["urgent", "reply", "frames"]
LANES: tuple[Lane, ...] = ("urgent", "reply", "frames")
"""The lanes, the first drained first."""


class Outbox:
    """The per-socket send queue (module docstring).

    Args:
        max_frames: routine frame messages kept waiting at most.
    """

    def __init__(self, max_frames: int = 4) -> None:
        self.max_frames = max_frames
        self._lanes: dict[Lane, deque[dict[str, Any]]] = {lane: deque() for lane in LANES}
        self._ready = asyncio.Event()
        self.dropped_frames = 0
        """Routine frame messages dropped unsent (superseded or beyond ``max_frames``)."""

    def put(self, message: dict[str, Any], lane: Lane = "reply") -> None:
        """Queue one message on ``lane`` (never waits). A frame message dropped unsent hands
        its safety events on to the message that replaces it: no event is lost to a client
        that fell behind, only routine samples."""
        frames = self._lanes["frames"]
        if lane == "urgent":
            for old in reversed(frames):
                _carry_events(old, message)
            self.dropped_frames += len(frames)
            frames.clear()
        queue = self._lanes[lane]
        queue.append(message)
        if lane == "frames" and len(queue) > self.max_frames:
            _carry_events(queue.popleft(), queue[0])
            self.dropped_frames += 1
        self._ready.set()

    def waiting(self, lane: Lane) -> int:
        """Messages waiting on one lane."""
        return len(self._lanes[lane])

    def pop(self) -> dict[str, Any] | None:
        """The next message to send (urgent, then replies, then frames), or None."""
        for lane in LANES:
            if self._lanes[lane]:
                return self._lanes[lane].popleft()
        self._ready.clear()
        return None

    async def get(self) -> dict[str, Any]:
        """The next message to send, waiting for one."""
        while True:
            message = self.pop()
            if message is not None:
                return message
            await self._ready.wait()

    async def drain_into(self, send: Callable[[dict[str, Any]], Awaitable[None]]) -> None:
        """The writer: send every message as it comes, in lane order, until cancelled (or
        until ``send`` fails: the socket is gone)."""
        while True:
            await send(await self.get())


def _frames_in(message: dict[str, Any]) -> list[dict[str, Any]]:
    batch = message.get("frames")
    return list(batch) if isinstance(batch, list) else [message]


def _carry_events(dropped: dict[str, Any], into: dict[str, Any]) -> None:
    """Put the safety events of a dropped frame message before those of ``into``'s first
    frame (``safety.events`` and ``safety.event_details``)."""
    target = _frames_in(into)[0].get("safety")
    if not isinstance(target, dict):
        return
    for key in ("events", "event_details"):
        carried = [e for f in _frames_in(dropped) for e in (f.get("safety") or {}).get(key, [])]
        if carried:
            target[key] = carried + list(target.get(key, []))
