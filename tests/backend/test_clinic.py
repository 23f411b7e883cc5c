"""The clinic's side of a session against a real server: a short session runs to its planned
end, then its summary, notes, sign-off, the two reports (built once, then cached), the FHIR
bundle, a comparison of two sessions, and discarding one that never started."""

from __future__ import annotations

import io
import time

import pypdf

from sessions import fhir
from tests.backend.conftest import LiveServer, new_patient, new_session, start_running


def run_to_the_end(api, patient_id: int, duration_s: float = 6.0) -> int:
    session_id = int(new_session(api, patient_id, duration_s=duration_s)["id"])
    start_running(api, session_id)
    deadline = time.monotonic() + duration_s + 60.0
    while time.monotonic() < deadline:
        state = api.get(f"/api/sessions/{session_id}").json()["state"]
        if state == "completed":
            return session_id
        assert state in ("running", "starting"), state
        time.sleep(0.2)
    raise AssertionError(f"session {session_id} did not end by itself")


def test_summary_notes_signoff_reports_fhir_compare_discard(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    patient_id = new_patient(api)
    first = run_to_the_end(api, patient_id)
    second = run_to_the_end(api, patient_id)

    summary = api.get(f"/api/sessions/{second}/summary").json()
    outcome = summary["outcome"]
    # steps: both legs' heel strikes as the server counted them live, two a gait cycle
    # (within one stride at the session's ends: it starts and ends where the clock stood)
    assert outcome["steps"] > 0 and abs(outcome["steps"] - 2 * outcome["gait_cycles"]) <= 2
    assert outcome["walking_time_s"] > 0 and outcome["distance_m"] > 0
    assert abs(outcome["distance_m"] - outcome["walking_time_s"] * 1.9 / 3.6) < 1e-9
    knee = outcome["joints"]["knee"]
    assert knee["actuated"] and 0.0 <= knee["effort_pct"] <= 100.0
    assert abs(knee["effort_pct"] + knee["robot_share_pct"] - 100.0) < 1e-9
    assert knee["e_rms_deg"] > 0
    assert summary["against_earlier"]["session_ids"] == [first]
    assert summary["therapist"] == "thera" and summary["signed_off_by"] is None
    assert any("assist-as-needed" in line for line in summary["settings"])

    # notes, then sign-off makes them final
    too_long = api.patch(f"/api/sessions/{second}/notes", json={"notes": "x" * 4001})
    assert too_long.status_code == 422 and "notes" in too_long.text and "4000" in too_long.text
    r = api.patch(
        f"/api/sessions/{second}/notes", json={"notes": "Good session; tired at the end."}
    )
    assert r.status_code == 200, r.text
    pdf = api.get(f"/api/sessions/{second}/report.pdf")
    assert pdf.status_code == 200 and pdf.headers["x-report-cached"] == "false"
    assert len(pypdf.PdfReader(io.BytesIO(pdf.content)).pages) == 2
    again = api.get(f"/api/sessions/{second}/report.pdf")
    assert again.headers["x-report-cached"] == "true" and again.content == pdf.content
    signed = api.post(f"/api/sessions/{second}/signoff")
    assert signed.status_code == 200, signed.text
    assert signed.json()["signed_off_by"] == "thera" and signed.json()["signed_off_at"]
    assert api.post(f"/api/sessions/{second}/signoff").status_code == 409
    late = api.patch(f"/api/sessions/{second}/notes", json={"notes": "changed my mind"})
    assert late.status_code == 409 and "signed off" in late.json()["detail"]
    rebuilt = api.get(f"/api/sessions/{second}/report.pdf")
    assert rebuilt.headers["x-report-cached"] == "false"
    text = "".join(p.extract_text() for p in pypdf.PdfReader(io.BytesIO(rebuilt.content)).pages)
    assert "Signed off by thera" in text and "Good session; tired at the end." in text
    technical = api.get(f"/api/sessions/{second}/report-technical.pdf")
    assert technical.status_code == 200
    assert len(pypdf.PdfReader(io.BytesIO(technical.content)).pages) >= 3

    bundle = api.get(f"/api/sessions/{second}/fhir")
    assert bundle.status_code == 200
    assert bundle.headers["content-type"].startswith("application/fhir+json")
    assert fhir.validate(bundle.json()).type == "collection"

    both = api.get(f"/api/sessions/{second}/compare/{first}").json()["sessions"]
    assert [s["session_id"] for s in both] == [second, first]

    # an ended session cannot be discarded or signed off before it ends
    assert api.delete(f"/api/sessions/{first}").status_code == 409
    never = new_session(api, patient_id)["id"]
    assert api.post(f"/api/sessions/{never}/signoff").status_code == 409
    assert api.delete(f"/api/sessions/{never}").status_code == 204
    assert api.get(f"/api/sessions/{never}").status_code == 404
    assert api.get(f"/api/sessions/{never}/summary").status_code == 404
