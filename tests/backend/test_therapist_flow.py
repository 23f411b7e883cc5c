"""The whole therapist flow against a real server: login → patient → session → start →
stream → change α/β → e-stop → reset → stop → report."""

from __future__ import annotations

import csv
import io
import json

import pypdf

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import collect, frames_of, open_socket, request, telemetry_url

FRAME_JOINT_KEYS = {
    "q_deg",
    "q_ref_deg",
    "tau_robot_nm",
    "tau_user_est_nm",
    "k_robot_nm_per_rad",
    "k_user_est_nm_per_rad",
}
DT_S = 1.0 / 200.0


def test_therapist_flow_end_to_end(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    assert api.get("/api/auth/me").json() == {
        "username": "thera",
        "role": "therapist",
        "sites": {"default": "member"},
    }
    patient_id = new_patient(api)
    created = new_session(api, patient_id, duration_s=300.0)
    session_id = created["id"]
    assert created["state"] == "created"
    assert created["controller"]["kind"] == "mpc" and created["alpha"] == 1.5e4

    started = start_running(api, session_id)
    assert started["state"] == "running"

    url = telemetry_url(live_server, session_id, live_server.token("thera"), rate_hz=50)
    with open_socket(url) as ws:
        # -- stream: the contract's keys, plausible values ------------------------------------
        frames = [f for m in collect(ws, 3.0) for f in frames_of(m)]
        assert len(frames) >= 60, f"only {len(frames)} frames in 3 s at 50 Hz"
        frame = frames[-1]
        assert set(frame) >= {"t", "phase_pct", "safety", "joints", "cost", "sent_at"}
        assert frame["safety"]["state"] in ("ok", "warning")
        assert set(frame["joints"]) == {"hip", "knee", "ankle"}  # the knee configuration
        assert set(frame["joints"]["knee"]) >= FRAME_JOINT_KEYS
        knees = [f["joints"]["knee"] for f in frames]
        assert all(0.0 <= k["q_deg"] <= 90.0 for k in knees), "knee flexion outside 0-90 deg"
        assert max(k["k_robot_nm_per_rad"] for k in knees) > 0.0
        assert frames[0]["t"] < frames[-1]["t"]
        assert all(0.0 <= f["phase_pct"] <= 100.0 for f in frames)
        # 3 s is more than a stride (1.7 s at 1.9 km/h): stance and swing both streamed, the
        # swing in the late part of the cycle (toe-off at about 64 %)
        swing = [f["phase_pct"] for f in frames if f["gait_phase"] == "swing"]
        stance = [f["phase_pct"] for f in frames if f["gait_phase"] == "stance"]
        assert swing and stance, {f["gait_phase"] for f in frames}
        assert min(swing) >= 55.0 and max(stance) <= 70.0, (min(swing), max(stance))

        # -- α/β: REST and the socket, both recorded --------------------------------------------
        r = api.patch(f"/api/sessions/{session_id}/weights", json={"alpha": 2.0e4, "beta": 2.0})
        assert r.status_code == 200, r.text
        assert r.json() == {"alpha": 2.0e4, "beta": 2.0}
        answer = request(ws, {"type": "set_weights", "alpha": 1.2e4, "beta": 1.5})
        assert answer == {"type": "ack", "of": "set_weights", "alpha": 1.2e4, "beta": 1.5}
        session = api.get(f"/api/sessions/{session_id}").json()
        assert (session["alpha"], session["beta"]) == (1.2e4, 1.5)

        # -- e-stop: zero torque from the tick it names, latched --------------------------------
        estop = api.post("/api/estop").json()
        assert estop["latched"] is True and session_id in estop["sessions"]
        from_t = estop["ticks"][str(session_id)] * DT_S
        after = [f for m in collect(ws, 1.0) for f in frames_of(m) if f["t"] >= from_t - 1e-6]
        assert after, "no frames after the e-stop"
        assert all(f["joints"]["knee"]["tau_command_nm"] == 0.0 for f in after)
        assert all(f["safety"]["state"] == "estop" for f in after)
        assert api.get("/api/estop").json()["latched"] is True
        other = new_session(api, patient_id)
        refused = api.post(f"/api/sessions/{other['id']}/start")
        assert refused.status_code == 409 and "e-stop" in refused.json()["detail"]

        # -- reset: re-armed, paused at zero torque; Resume ramps assistance in ------------------
        assert api.post("/api/estop/reset").json()["latched"] is False
        waiting = [f for m in collect(ws, 1.0) for f in frames_of(m)]
        assert waiting[-1]["safety"]["state"] in ("ok", "warning")
        assert all(f["joints"]["knee"]["tau_command_nm"] == 0.0 for f in waiting)
        assert all(f["run_state"] == "paused" for f in waiting[-10:])
        assert api.get(f"/api/sessions/{session_id}").json()["state"] == "paused"
        resumed = api.post(f"/api/sessions/{session_id}/resume")
        assert resumed.status_code == 200 and resumed.json()["state"] == "running", resumed.text
        later = [f for m in collect(ws, 2.5) for f in frames_of(m)]
        assert later[-1]["safety"]["state"] in ("ok", "warning")
        assert any(abs(f["joints"]["knee"]["tau_command_nm"] or 0.0) > 0.1 for f in later)

    # -- stop and report ----------------------------------------------------------------------------
    stopped = api.post(f"/api/sessions/{session_id}/stop")
    assert stopped.status_code == 200, stopped.text
    assert stopped.json()["state"] == "completed"
    assert "thera" in stopped.json()["end_reason"]
    assert api.post(f"/api/sessions/{session_id}/stop").status_code == 409

    report = api.get(f"/api/sessions/{session_id}/report.json")
    assert report.status_code == 200
    summary = json.loads(report.text)
    changes = [(c["parameter"], c["new_value"]) for c in summary["parameter_changes"]]
    assert ("alpha", 2.0e4) in changes and ("beta", 1.5) in changes
    kinds = {e["kind"] for e in summary["safety_events"]}
    assert {"estop", "reset"} <= kinds
    assert summary["session"]["recorded_frames"] > 0
    assert "knee" in summary["metrics"]

    metrics = list(
        csv.DictReader(io.StringIO(api.get(f"/api/sessions/{session_id}/report.csv").text))
    )
    assert metrics and {"step", "joint", "e_rms_deg"} <= set(metrics[0])
    telemetry = api.get(f"/api/sessions/{session_id}/telemetry.csv").text.splitlines()
    assert len(telemetry) - 1 == summary["session"]["recorded_frames"]
    pdf = api.get(f"/api/sessions/{session_id}/report.pdf")
    assert pdf.headers["content-type"] == "application/pdf"
    assert len(pypdf.PdfReader(io.BytesIO(pdf.content)).pages) == 2  # the clinical report

    progress = api.get(f"/api/patients/{patient_id}/progress")
    assert progress.status_code == 200
    assert progress.json()["sessions"], progress.text
