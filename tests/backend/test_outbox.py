"""The socket's send queue: a frame that changes the safety state goes ahead of the routine
frames queued (and replaces them), answers are never dropped, routine frames stay bounded."""

from __future__ import annotations

import asyncio
from typing import Any

from backend.outbox import Outbox


def test_a_safety_change_jumps_the_queue_and_supersedes_routine_frames() -> None:
    box = Outbox(max_frames=4)
    for i in range(3):
        box.put({"t": i, "safety": {"state": "ok"}}, "frames")
    box.put({"type": "ack", "of": "heartbeat"}, "reply")
    box.put({"t": 3, "safety": {"state": "estop"}}, "urgent")
    assert box.pop() == {"t": 3, "safety": {"state": "estop"}}
    assert box.pop() == {"type": "ack", "of": "heartbeat"}
    assert box.pop() is None  # the three "ok" frames were older than the stop
    assert box.dropped_frames == 3


def test_routine_frames_are_bounded_newest_kept_and_replies_never_dropped() -> None:
    box = Outbox(max_frames=2)
    for i in range(10):
        box.put({"t": i}, "frames")
        box.put({"type": "ack", "n": i}, "reply")
    sent = [box.pop() for _ in range(12)]
    assert [m["n"] for m in sent[:10] if m is not None] == list(range(10))
    assert sent[10:] == [{"t": 8}, {"t": 9}]
    assert box.dropped_frames == 8


def test_the_writer_sends_urgent_first_while_routine_frames_wait() -> None:
    async def scenario() -> list[Any]:
        box = Outbox()
        sent: list[Any] = []
        release = asyncio.Event()

        async def slow_send(message: dict[str, Any]) -> None:
            await release.wait()  # a client reading slowly: the writer is held up here
            sent.append(message)

        writer = asyncio.create_task(box.drain_into(slow_send))
        box.put({"t": 0}, "frames")
        await asyncio.sleep(0)  # the writer took frame 0 and is sending it
        box.put({"t": 1}, "frames")
        box.put({"t": 2}, "frames")
        box.put({"t": 3, "state": "estop"}, "urgent")
        release.set()
        for _ in range(20):
            await asyncio.sleep(0)
        writer.cancel()
        return sent

    assert asyncio.run(scenario()) == [{"t": 0}, {"t": 3, "state": "estop"}]


def test_a_dropped_frame_hands_its_safety_events_on() -> None:
    def frame(t: int, kind: str | None = None) -> dict[str, Any]:
        details = [{"kind": kind, "t_s": t}] if kind else []
        return {
            "t": t,
            "safety": {"state": "ok", "events": [kind] if kind else []}
            | {"event_details": details},
        }

    box = Outbox(max_frames=1)
    box.put(frame(0, "rom_fade"), "frames")
    box.put(frame(1), "frames")  # frame 0 dropped: its rom_fade rides on frame 1
    box.put({"frames": [frame(2, "reset"), frame(3)]}, "urgent")  # frame 1 superseded
    sent = box.pop()
    assert sent is not None
    first = sent["frames"][0]["safety"]
    assert first["events"] == ["rom_fade", "reset"]
    assert [d["kind"] for d in first["event_details"]] == ["rom_fade", "reset"]
    assert box.pop() is None
