"""Telemetry fan-out: a client that never reads slows neither the loop nor other clients."""

from __future__ import annotations

import itertools
import json
import time

import msgpack

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import StalledClient, frames_of, open_socket, telemetry_url

WINDOW_S = 8.0


def _live(api, sid: int) -> dict:
    return api.get(f"/api/sessions/{sid}").json()["live"]


def test_a_stalled_client_slows_nobody(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    sid = new_session(api, new_patient(api), duration_s=120.0)["id"]
    start_running(api, sid)
    token = live_server.token("thera")
    stalled = StalledClient(telemetry_url(live_server, sid, token, rate_hz=200, control="false"))
    try:
        with open_socket(telemetry_url(live_server, sid, token, rate_hz=50)) as ws:
            time.sleep(2.0)  # the stalled client's buffers fill meanwhile
            before = _live(api, sid)
            ts: list[float] = []
            latencies: list[float] = []
            end = time.monotonic() + WINDOW_S
            while time.monotonic() < end:
                message = ws.recv(timeout=5)
                for f in frames_of(message):
                    ts.append(f["t"])
                    latencies.append(time.time() - f["sent_at"])
            after = _live(api, sid)
    finally:
        stalled.close()
        api.post(f"/api/sessions/{sid}/stop")
    span = ts[-1] - ts[0]
    rate = (len(ts) - 1) / span
    assert rate >= 45.0, f"the reading client got {rate:.1f} frames/s of loop time"
    # gross stall bound in wall time (a blocked sender once stopped the stream): the rate
    # itself is benchmarks/bench_websocket.py's business
    assert (len(ts) - 1) / WINDOW_S >= 20.0, f"{len(ts)} frames in {WINDOW_S} s of wall time"
    assert all(b > a for a, b in itertools.pairwise(ts)), "frames out of order"
    ticks = after["tick"] - before["tick"]
    # gross stalls only (a blocked sender once stopped the loop): timing is a benchmark's job
    assert ticks >= 0.5 * 200 * WINDOW_S, f"the loop ran {ticks} ticks in {WINDOW_S} s"
    misses = after["misses"] - before["misses"]
    assert misses <= 0.5 * ticks, f"{misses} deadline misses in {ticks} ticks"
    latencies.sort()
    assert latencies[len(latencies) // 2] < 1.0  # frames are not queued behind the stalled one


def test_msgpack_and_a_chosen_rate(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    sid = new_session(api, new_patient(api), duration_s=60.0)["id"]
    start_running(api, sid)
    try:
        url = telemetry_url(
            live_server, sid, live_server.token("thera"), rate_hz=20, format="msgpack"
        )
        with open_socket(url) as ws:
            frames = []
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                message = ws.recv(timeout=5)
                assert isinstance(message, bytes)
                frames += frames_of(msgpack.unpackb(message))
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    spacing = [b["t"] - a["t"] for a, b in itertools.pairwise(frames)]
    assert len(frames) >= 40
    assert min(spacing) >= 0.045, "frames closer than the 20 Hz grid"
    assert abs(sum(spacing) / len(spacing) - 0.05) < 0.01
    assert json.dumps(frames[-1])  # the same frame as the JSON form


def test_frames_name_the_loop_tick_of_their_safety_state(live_server: LiveServer) -> None:
    """A screen orders its badge by ``loop_tick`` (the status's tick count, the counter of
    ``live.tick`` and of the e-stop's acknowledged tick): on one socket it never goes back,
    and every frame stamped after the tick at which the loop acknowledged the press says
    "estop", so a screen may drop anything stamped at or before it."""
    api = live_server.client("thera")
    sid = new_session(api, new_patient(api), duration_s=120.0)["id"]
    start_running(api, sid)
    frames: list[dict] = []

    def receive(ws, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frames.extend(frames_of(ws.recv(timeout=5)))

    try:
        with open_socket(telemetry_url(live_server, sid, live_server.token("thera"))) as ws:
            receive(ws, 1.0)
            before = _live(api, sid)
            pressed = api.post("/api/estop").json()
            receive(ws, 1.5)
            after = _live(api, sid)
    finally:
        api.post("/api/estop/reset")
        api.post(f"/api/sessions/{sid}/stop")
    ack = pressed["acknowledged"][str(sid)]
    assert ack["estop"] is True, pressed
    ticks = [f["loop_tick"] for f in frames]
    assert all(isinstance(t, int) and t > 0 for t in ticks), ticks[:5]
    assert ticks == sorted(ticks), "loop_tick went back on one socket"
    assert before["tick"] <= ack["tick"] < after["tick"], (before["tick"], ack, after["tick"])
    assert after["safety_state"] == "estop"
    earlier = [f for f in frames if f["loop_tick"] <= ack["tick"]]
    later = [f for f in frames if f["loop_tick"] > ack["tick"]]
    assert earlier and {f["safety"]["state"] for f in earlier} <= {"ok", "warning"}, earlier[-1:]
    assert later and all(f["safety"]["state"] == "estop" for f in later), later[:1]
