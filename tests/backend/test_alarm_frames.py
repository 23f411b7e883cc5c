"""Alarms by priority in the dashboard's frames (issue 16 point 4): a low-priority notice that
stands and clears, not a badge; a passive joint that does not stop the session."""

from __future__ import annotations

import math

from backend.frames import NoticeBoard, safety_priority
from controller.runtime.safety import SafetyEvent
from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url


def _event(kind: str, joint: str = "knee", t_s: float = 1.0) -> SafetyEvent:
    return SafetyEvent(t_s, 200, kind, joint, 71.5, 71.3, f"{kind} at the {joint}")


def test_the_notice_board_follows_set_clear_and_reset() -> None:
    board = NoticeBoard()
    board.update(_event("rom_warning"))
    board.update(_event("rom_warning", "hip"))
    board.update(_event("torque_limit"))  # medium: shown by the state, not a standing notice
    assert [(n["joint"], n["priority"]) for n in board.active()] == [
        ("knee", "low"),
        ("hip", "low"),
    ]
    assert board.active()[0]["limit"] == 71.3 and board.active()[0]["t_s"] == 1.0
    board.update(_event("rom_warning_cleared", "knee"))
    assert [n["joint"] for n in board.active()] == ["hip"]
    board.update(SafetyEvent(2.0, 400, "reset", "", math.nan, math.nan, "reset"))
    assert board.active() == []
    assert [safety_priority(s, []) for s in ("ok", "warning", "stopped", "estop")] == [
        None,
        "medium",
        "high",
        "high",
    ]
    assert safety_priority("ok", [{"kind": "rom_warning"}]) == "low"


def test_foot_drop_on_the_knee_exoskeleton_streams_a_notice_and_keeps_assisting(
    live_server: LiveServer,
) -> None:
    """The issue's case: foot-drop, knee exoskeleton, MPC. The passive ankle passes -35 deg
    within the first swing; the frames carry one low-priority notice for it, the session
    is never stopped and the knee keeps its torque."""
    api = live_server.client("thera")
    session = new_session(api, new_patient(api), preset="foot-drop", duration_s=60.0)
    sid = session["id"]
    start_running(api, sid)
    url = telemetry_url(live_server, sid, live_server.token("thera"), rate_hz=50)
    try:
        with open_socket(url) as ws:
            frames = [f for m in collect(ws, 4.0) for f in frames_of(m)]
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    assert len(frames) >= 50
    late = frames[len(frames) // 2 :]
    assert all(f["safety"]["state"] in ("ok", "warning") for f in frames)
    assert min(f["joints"]["ankle"]["q_deg"] for f in frames) < -35.0  # past the old stop
    # the warning stands while the ankle drops in swing and clears in stance (the whole cycle)
    seen = {(n["kind"], n["joint"], n["priority"]) for f in late for n in f["safety"]["notices"]}
    assert seen == {("rom_warning", "ankle", "low")}
    noticed = [f for f in late if f["safety"]["notices"]]
    assert noticed and "passive ankle" in noticed[-1]["safety"]["notices"][0]["message"]
    assert {f["safety"]["priority"] for f in late} <= {None, "low", "medium"}
    assert max(abs(f["joints"]["knee"]["tau_command_nm"] or 0.0) for f in late) > 0.5
    stored = api.get(f"/api/sessions/{sid}").json()
    assert stored["state"] == "completed" and "thera" in stored["end_reason"]  # by the stop
