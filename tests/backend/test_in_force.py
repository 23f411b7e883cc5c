"""Recorded = in force (issue 16 point 9), against a real server over HTTP.

The stored robot damping is the one the loop applied; a controller that cannot act on the
chosen exoskeleton is refused with a 422 naming the joints it needs; every controller kind's
defaults are served, so a form can reset them when the kind changes.
"""

from __future__ import annotations

import csv
import io
import time

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running


def test_an_mpc_session_records_the_damping_it_applies(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    session = new_session(api, new_patient(api), controller={"kind": "mpc"}, duration_s=60.0)
    sid = session["id"]
    damping = session["controller"]["damping_nms_per_rad"]
    assert damping == 2.0  # the product's default, stored with the session
    start_running(api, sid)
    deadline = time.monotonic() + 30.0
    while api.get(f"/api/sessions/{sid}").json()["recorded_frames"] < 200:
        assert time.monotonic() < deadline, "fewer than 200 frames recorded in 30 s"
        time.sleep(0.2)
    assert api.post(f"/api/sessions/{sid}/stop").status_code == 200
    r = api.get(f"/api/sessions/{sid}/telemetry.csv")
    assert r.status_code == 200, r.text
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assisting = [row for row in rows if float(row["robot_stiffness_nm_per_rad[knee]"]) > 0.0]
    assert len(assisting) >= 100
    assert {float(row["robot_damping_nms_per_rad[knee]"]) for row in assisting} == {damping}
    # the joints it does not drive have none
    assert {float(row["robot_damping_nms_per_rad[ankle]"]) for row in rows} == {0.0}


def test_a_controller_that_cannot_act_on_the_exoskeleton_is_refused(
    live_server: LiveServer,
) -> None:
    api = live_server.client("thera")
    patient = new_patient(api)
    body = {
        "patient_id": patient,
        "preset": "moderate",
        "exoskeleton": "knee",
        "controller": {"kind": "oscillator"},
    }
    r = api.post("/api/sessions", json=body)
    assert r.status_code == 422, r.text
    detail = str(r.json()["detail"])
    assert "oscillator" in detail and "hip" in detail and "'knee' exoskeleton" in detail
    # where the hip is actuated it is accepted
    ok = api.post("/api/sessions", json={**body, "exoskeleton": "hip"})
    assert ok.status_code == 201, ok.text
    # and a change of kind is checked the same way (researchers may change it)
    resa = live_server.client("resa")
    knee = new_session(api, patient, controller={"kind": "fixed"}, alpha=None, beta=None)
    r = resa.patch(f"/api/sessions/{knee['id']}/controller", json={"kind": "oscillator"})
    assert r.status_code == 422, r.text
    assert "hip" in str(r.json()["detail"])
    assert api.get(f"/api/sessions/{knee['id']}").json()["controller"]["kind"] == "fixed"


def test_each_controller_kind_serves_its_own_defaults(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    r = api.get("/api/controllers")
    assert r.status_code == 200, r.text
    kinds = r.json()
    presets = api.get("/api/presets").json()
    assert sorted(kinds) == sorted(presets["controllers"])
    assert kinds["optimal"]["defaults"]["alpha"] == 10000.0
    assert kinds["optimal"]["defaults"]["damping_on"] == "velocity_error"
    assert kinds["mpc"]["defaults"]["alpha"] == 15000.0
    assert kinds["mpc"]["weights"] and not kinds["fixed"]["weights"]
    assert kinds["oscillator"]["acts_on"] == ["hip"]
    assert kinds["fixed"]["acts_on"] == ["hip", "knee", "ankle"]
    for kind, entry in kinds.items():  # the same defaults a new session stores
        assert entry["defaults"] == presets["controller_defaults"][kind]
