"""The plan for the next session, over HTTP against a running server whose store holds a
recovering patient's simulated course: the trend it quotes is the stored estimates', every
value is bounded and within the stated step of the last session's, and a decision is stored
and audited."""

from __future__ import annotations

from pathlib import Path

from backend.devserver import LiveServer
from sessions.course import simulate_course
from sessions.db import SQLITE_FILENAME, open_database
from sessions.planner import BETA_FACTOR, CEILING_STEP_NM_PER_RAD, SPEED_STEP_KMH
from sessions.progress import session_summary
from tests.backend.conftest import new_patient, unique_code


def _course(live_server: LiveServer, code: str, sessions: int, recovery: float) -> dict:
    url = f"sqlite:///{Path(live_server.env['EXOTUTOR_DATA_DIR']) / SQLITE_FILENAME}"
    database = open_database(url, recover=False)
    try:
        return simulate_course(
            {},
            preset="moderate",
            sessions=sessions,
            recovery=recovery,
            seed=3,
            steps=4,
            database=database,
            patient=code,
        )
    finally:
        database.close()


def test_plan_reads_the_trend_keeps_bounds_and_steps_and_audits_the_decision(
    live_server: LiveServer,
) -> None:
    api = live_server.client("thera")
    code = unique_code("PLAN")
    patient_id = new_patient(api, code=code)
    course = _course(live_server, code, 5, 0.5)

    r = api.get(f"/api/patients/{patient_id}/plan")
    assert r.status_code == 200, r.text
    plan = r.json()
    last = course["sessions"][-1]
    assert plan["based_on_session_id"] == last["session_id"]
    assert plan["step_rule"]["beta"] and plan["step_rule"]["stiffness_max_nm_per_rad"]

    # the trend is the stored estimates of the sessions it names
    beta = plan["settings"]["beta"]
    trend = beta["trend"]
    sub = 0 if "early" in trend["metric"] else 1
    database = open_database(
        f"sqlite:///{Path(live_server.env['EXOTUTOR_DATA_DIR']) / SQLITE_FILENAME}",
        recover=False,
    )
    try:
        with database.session() as db:
            stored = [
                session_summary(db, sid)
                .joints["knee"]
                .patient_stiffness_by_subphase_nm_per_rad[sub]
                for sid in trend["sessions"]
            ]
    finally:
        database.close()
    assert trend["values"] == [round(k, 1) for k in stored]
    assert trend["values"][-1] > trend["values"][0]  # a recovering patient got stronger
    assert f"{trend['values'][0]:.0f}" in beta["reason"] and "N·m/rad" in beta["reason"]

    # a recovering patient gets less support, within one step of the last session
    assert beta["value"] > beta["last"]
    assert beta["value"] <= beta["last"] * BETA_FACTOR + 1e-9
    ceiling = plan["settings"]["stiffness_max_nm_per_rad"]
    assert ceiling["value"] < ceiling["last"]
    assert ceiling["last"] - ceiling["value"] <= CEILING_STEP_NM_PER_RAD + 1e-9
    assert ceiling["value"] <= plan["limits"]["stiffness_max_nm_per_rad"]
    speed = plan["settings"]["speed_kmh"]
    assert abs(speed["value"] - speed["last"]) <= SPEED_STEP_KMH + 1e-9
    for name in (
        "controller",
        "alpha",
        "beta",
        "stiffness_max_nm_per_rad",
        "speed_kmh",
        "duration_s",
    ):
        assert plan["settings"][name]["reason"].endswith("."), name

    # asking again with nothing new gives the same stored proposal
    assert api.get(f"/api/patients/{patient_id}/plan").json()["id"] == plan["id"]

    changed = {"beta": beta["last"]}
    r = api.post(
        f"/api/patients/{patient_id}/plan/{plan['id']}/decision",
        json={"action": "change", "settings": changed},
    )
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "changed"
    assert r.json()["accepted_settings"]["beta"] == beta["last"]
    again = api.post(
        f"/api/patients/{patient_id}/plan/{plan['id']}/decision", json={"action": "accept"}
    )
    assert again.status_code == 409

    rows = (
        live_server.client("admin")
        .get("/api/admin/audit", params={"subject": f"patient {patient_id}"})
        .json()
    )
    actions = [row["action"] for row in rows]
    assert "plan_proposed" in actions and "plan_changed" in actions
    row = next(row for row in rows if row["action"] == "plan_changed")
    assert row["details"]["changed"] == ["beta"]


def test_a_patient_without_sessions_gets_the_defaults_said_so(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    patient_id = new_patient(api)
    plan = api.get(f"/api/patients/{patient_id}/plan").json()
    assert plan["based_on_session_id"] is None
    assert "no earlier session" in plan["settings"]["controller"]["reason"]
    assert api.get("/api/patients/999999/plan").status_code == 404
