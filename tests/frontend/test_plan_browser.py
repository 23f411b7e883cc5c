"""The plan for the next session on the patient's page, in a real browser against the real
server: the proposal beside the last session's settings, Accept filling the new-session form
and leaving an audit row, and the stiffness chart of the session it starts marking, per step,
the cost term that moved the stiffness."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from backend.devserver import PASSWORD
from sessions.course import simulate_course
from sessions.db import SQLITE_FILENAME, open_database
from tests.frontend.pages import TIMEOUT_MS, expect, log_in, tid

PATIENT = "PLN-001"


def test_accept_fills_the_form_is_audited_and_the_chart_marks_the_driver(
    live_server: Any, page: Any
) -> None:
    live_server.add_user("paula", "therapist")
    api = live_server.client("paula")
    r = api.post("/api/patients", json={"code": PATIENT, "height_m": 1.74, "mass_kg": 78.0})
    assert r.status_code == 201, r.text
    patient_id = r.json()["id"]
    database = open_database(
        f"sqlite:///{Path(live_server.env['EXOTUTOR_DATA_DIR']) / SQLITE_FILENAME}",
        recover=False,
    )
    try:  # three sessions of a recovering patient, stored as the server stores sessions
        simulate_course(
            {},
            preset="moderate",
            sessions=3,
            recovery=0.5,
            seed=5,
            steps=3,
            database=database,
            patient=PATIENT,
        )
    finally:
        database.close()

    log_in(page, live_server.base_url, "paula", PASSWORD)
    page.select_option(tid("patient-select"), str(patient_id))
    expect(page.locator(tid("plan-panel"))).to_be_visible()
    expect(page.locator(tid("plan-row-beta"))).to_contain_text("N·m/rad")
    expect(page.locator(tid("plan-rule"))).to_contain_text("Step rule")
    plan = api.get(f"/api/patients/{patient_id}/plan").json()
    values = {k: s["value"] for k, s in plan["settings"].items()}
    expect(page.locator(tid("plan-last-beta"))).not_to_have_text("–")

    page.click(tid("plan-accept"))
    expect(page.locator(tid("plan-status"))).to_contain_text("accepted")
    assert page.locator(tid("session-controller")).input_value() == values["controller"]
    assert float(page.locator(tid("session-beta")).input_value()) == values["beta"]
    assert float(page.locator(tid("session-alpha")).input_value()) == values["alpha"]
    ceiling = values["stiffness_max_nm_per_rad"]
    assert float(page.locator(tid("session-ceiling")).input_value()) == ceiling
    assert float(page.locator(tid("session-speed")).input_value()) == values["speed_kmh"]
    assert float(page.locator(tid("session-duration")).input_value()) == values["duration_s"]

    rows = (
        live_server.client("admin")
        .get("/api/admin/audit", params={"action": "plan_accepted"})
        .json()
    )
    mine = [row for row in rows if row["subject"] == f"patient {patient_id}"]
    assert mine and mine[0]["actor"] == "paula"
    assert mine[0]["details"]["settings"]["beta"] == values["beta"]

    # the session the plan filled runs with its settings; its stiffness chart marks drivers
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    session_id = int(page.locator(tid("session-id")).inner_text())
    stored = api.get(f"/api/sessions/{session_id}").json()
    assert stored["beta"] == values["beta"]
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running")
    expect(page.locator(tid("plot-stiffness"))).to_have_attribute(
        "data-driver-marks", re.compile(r"^[1-9]\d*$"), timeout=3 * TIMEOUT_MS
    )
    api.post(f"/api/sessions/{session_id}/stop")
