"""The first seconds of a live session: a socket opened at any moment gets frames at once,
live changes in between included (the stall: a socket opened right after a start and a
controller change once waited ~7 s for its first frame and the link-loss policy fired),
and a heartbeat is never held behind a command that waits for the loop.

The bound asserted is a gross stall (3 s, on a shared 2-core machine): the figures themselves are printed and belong to
the benchmarks (the issue's target is 0.2 s).
"""

from __future__ import annotations

import json
import random
import time

import pytest

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import frames_of, open_socket, request, telemetry_url

STALL_S = 3.0


def _first_frame_s(url: str) -> float:
    started = time.perf_counter()
    with open_socket(url) as ws:
        while True:
            left = STALL_S * 5 - (time.perf_counter() - started)
            if left <= 0:
                return float("inf")
            if frames_of(json.loads(ws.recv(timeout=left))):
                return time.perf_counter() - started


@pytest.mark.parametrize("seed", [0, 1])
def test_sockets_opened_at_random_moments_get_frames_at_once(
    live_server: LiveServer, seed: int
) -> None:
    rng = random.Random(seed)
    api = live_server.client("resa")  # researchers change controller parameters live
    sid = int(new_session(api, new_patient(api), duration_s=60.0)["id"])
    start_running(api, sid)
    url = telemetry_url(live_server, sid, live_server.token("resa"))
    began = time.monotonic()
    waits: list[float] = []
    changes = 0
    try:
        while time.monotonic() - began < 10.0:
            time.sleep(rng.uniform(0.0, 0.8))
            if rng.random() < 0.6:  # a live change between the openings
                change = rng.choice(
                    [
                        ("weights", {"alpha": rng.uniform(5e3, 2e4), "beta": rng.uniform(0.5, 2)}),
                        ("controller", {"horizon": rng.choice([10, 15, 20])}),
                    ]
                )
                r = api.patch(f"/api/sessions/{sid}/{change[0]}", json=change[1])
                assert r.status_code in (200, 429), r.text  # 429: the change budget
                changes += r.status_code == 200
            waits.append(_first_frame_s(url))
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    print(
        f"\nfirst frame after opening: max {max(waits) * 1e3:.0f} ms, "
        f"median {sorted(waits)[len(waits) // 2] * 1e3:.0f} ms over {len(waits)} sockets, "
        f"{changes} live changes"
    )
    assert changes >= 1 and len(waits) >= 5
    assert max(waits) < STALL_S, waits


def test_a_heartbeat_is_answered_while_a_command_waits(live_server: LiveServer) -> None:
    """Messages are counted (link loss) and heartbeats answered the moment they arrive,
    while weights sent just before are still being applied by the loop."""
    api = live_server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=60.0)["id"])
    start_running(api, sid)
    try:
        with open_socket(telemetry_url(live_server, sid, live_server.token("thera"))) as ws:
            ws.send(json.dumps({"type": "set_weights", "alpha": 1.1e4, "beta": 1.0}))
            assert request(ws, {"type": "heartbeat"})["of"] in ("heartbeat", "set_weights")
            replies = [request(ws, {"type": "heartbeat"}) for _ in range(3)]
            assert all(r["type"] == "ack" for r in replies)
            observer = open_socket(
                telemetry_url(live_server, sid, live_server.token("thera"), control="false")
            )
            with observer:
                refused = request(observer, {"type": "set_weights", "alpha": 1e4, "beta": 1.0})
                assert refused["type"] == "error" and "take control" in refused["detail"]
                estop = request(observer, {"type": "estop"})  # every screen can stop
                assert estop["type"] == "ack" and estop["latched"] is True
    finally:
        api.post("/api/estop/reset")
        api.post(f"/api/sessions/{sid}/stop")
