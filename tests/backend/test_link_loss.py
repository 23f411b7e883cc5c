"""Link-loss policies: when every controlling client is gone, the session's policy runs."""

from __future__ import annotations

import time

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import StalledClient, open_socket, request, telemetry_url


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def test_ramp_to_transparent_and_back(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    policy = {"policy": "ramp", "timeout_s": 1.0, "ramp_s": 1.0}
    sid = new_session(api, new_patient(api), link_loss=policy)["id"]
    start_running(api, sid)
    live = lambda: api.get(f"/api/sessions/{sid}").json()["live"]  # noqa: E731
    url = telemetry_url(live_server, sid, live_server.token("thera"))
    try:
        time.sleep(2.0)  # REST-only so far: the watchdog is not armed
        assert live()["assistance_scale"] == 1.0 and live()["link_loss"] == "ok"
        with open_socket(url) as ws:
            assert request(ws, {"type": "heartbeat"})["type"] == "ack"
        lost_at = time.monotonic()
        assert _wait(lambda: live()["assistance_scale"] == 0.0, 10.0), live()
        assert time.monotonic() - lost_at >= 1.0 + 1.0 - 0.3  # the timeout, then the ramp
        assert live()["link_loss"] == "lost"
        assert live()["run_state"] == "running"  # the patient keeps walking, unassisted
        with open_socket(url) as ws:

            def back() -> bool:
                request(ws, {"type": "heartbeat"})  # a client that stays: it keeps beating
                return live()["assistance_scale"] == 1.0

            assert _wait(back, 10.0), live()
            assert live()["link_loss"] == "ok"
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    events = api.get(f"/api/sessions/{sid}/report.json").json()["safety_events"]
    messages = [e["message"] for e in events if e["kind"] in ("link_loss", "link_restored")]
    assert any("link lost" in m and "ramp" in m for m in messages), messages
    assert any("link restored" in m for m in messages), messages


def test_stop_policy_ends_the_session_when_clients_go_silent(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    policy = {"policy": "stop", "timeout_s": 1.0, "ramp_s": 0.0}
    sid = new_session(api, new_patient(api), link_loss=policy)["id"]
    start_running(api, sid)
    silent = StalledClient(telemetry_url(live_server, sid, live_server.token("thera")))
    try:  # connected but silent: no heartbeat, so it counts as gone after the timeout
        ended = _wait(lambda: api.get(f"/api/sessions/{sid}").json()["state"] == "aborted", 15.0)
    finally:
        silent.close()
    session = api.get(f"/api/sessions/{sid}").json()
    assert ended, session
    assert "link lost" in session["end_reason"] and session["live"] is None
