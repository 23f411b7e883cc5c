"""A patient's range of motion from the session form: bounded by the exoskeleton's mechanical
range, in force in the session's supervisor, and a stop that re-triggers after a safety reset
says so (``live.stop.again``) and is listed in the frames with its kind, joint and time."""

from __future__ import annotations

import time
from typing import Any

from backend.devserver import LiveServer
from tests.backend.conftest import new_patient, new_session
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url


def _details(ws: Any, seconds: float) -> list[dict[str, Any]]:
    """The safety event details the frames carry for ``seconds`` (reading keeps the socket
    flowing while the test waits)."""
    return [
        d for m in collect(ws, seconds) for f in frames_of(m) for d in f["safety"]["event_details"]
    ]


def _wait_stop(api: Any, ws: Any, sid: int, seen: list[dict[str, Any]]) -> dict[str, Any]:
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        live = api.get(f"/api/sessions/{sid}").json()["live"]
        if live and live["safety_state"] == "stopped" and live["stop"]:
            return dict(live["stop"])
        seen += _details(ws, 0.2)
    raise AssertionError(f"session {sid} never stopped")


def test_the_presets_give_the_mechanical_range_and_a_wider_one_is_refused(
    live_server: LiveServer,
) -> None:
    api = live_server.client("thera")
    bounds = api.get("/api/presets").json()["bounds"]["rom_deg"]
    low, high = bounds["knee"]
    assert low < 10.0 and high > 60.0  # the walking range widened by the stop margin
    patient = new_patient(api)
    r = api.post(
        "/api/sessions",
        json={"patient_id": patient, "rom_deg": {"knee": [low, high + 5.0]}},
    )
    assert r.status_code == 422, r.text
    assert "mechanical range" in r.text and f"{high:g}" in r.text
    r = api.post("/api/sessions", json={"patient_id": patient, "rom_deg": {"elbow": [0, 10]}})
    assert r.status_code == 422, r.text


def test_a_narrow_knee_range_stops_the_session_and_a_reset_into_it_says_stopped_again(
    live_server: LiveServer,
) -> None:
    api = live_server.client("thera")
    session = new_session(api, new_patient(api), rom_deg={"knee": [0.0, 15.0]}, duration_s=60.0)
    sid = int(session["id"])  # type: ignore[call-overload]
    r = api.post(f"/api/sessions/{sid}/start")  # it stops within its first swing: no
    assert r.status_code == 200, r.text  # "running" to wait for
    deadline = time.monotonic() + 90.0
    while api.get(f"/api/sessions/{sid}").json()["state"] == "starting":
        assert time.monotonic() < deadline, "the loop never started"
        time.sleep(0.05)
    url = telemetry_url(live_server, sid, live_server.token("thera"), rate_hz=50)
    try:
        with open_socket(url) as ws:
            details: list[dict[str, Any]] = []
            first = _wait_stop(api, ws, sid, details)
            assert first["kind"] == "rom_stop" and first["joint"] == "knee", first
            assert first["again"] is False
            # the knee swings past 35 deg (15 + the stop margin) at every step: a reset
            # while the leg walks on brings the stop back, and the server says so
            deadline = time.monotonic() + 30.0
            again: dict[str, Any] | None = None
            while again is None and time.monotonic() < deadline:
                r = api.post(f"/api/sessions/{sid}/safety/reset", json={"reason": "test"})
                assert r.status_code == 200, r.text
                details += _details(ws, 1.5)
                live = api.get(f"/api/sessions/{sid}").json()["live"]
                stop = live["stop"]
                if live["safety_state"] == "stopped" and stop and stop["t_s"] > first["t_s"]:
                    again = dict(stop)
            assert again is not None and again["again"] is True, again
            details += _details(ws, 1.0)
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    # the reset and the stop after it reached the socket with kind, joint and time (the screen
    # words them from the vocabulary and keys one row per stop by kind and time; the first
    # stop may predate the socket)
    stops = {
        (d["kind"], d["joint"], round(d["t_s"], 2)) for d in details if d["kind"] == "rom_stop"
    }
    assert ("rom_stop", "knee", round(again["t_s"], 2)) in stops, stops
    assert any(d["kind"] == "reset" for d in details)
