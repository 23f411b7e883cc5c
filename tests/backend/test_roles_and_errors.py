"""Roles (401/403), bad input (422 naming the field and range), states (409), ids (404)."""

from __future__ import annotations

import itertools
import time

import httpx
import jwt
import pytest
from websockets.exceptions import ConnectionClosed

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running, unique_code
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url

PROTECTED = [
    ("GET", "/api/presets"),
    ("GET", "/api/patients"),
    ("POST", "/api/patients"),
    ("GET", "/api/sessions"),
    ("POST", "/api/sessions"),
    ("POST", "/api/estop"),
    ("POST", "/api/estop/reset"),
    ("GET", "/api/users"),
    ("GET", "/api/viewer"),
]


def test_health_is_public_and_everything_else_needs_a_token(live_server: LiveServer) -> None:
    anonymous = live_server.client()
    assert anonymous.get("/api/health").json()["status"] == "ok"
    for method, path in PROTECTED:
        r = anonymous.request(method, path)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["www-authenticate"] == "Bearer"
    forged = jwt.encode(
        {"sub": "thera", "uid": 1, "role": "admin", "exp": time.time() + 60},
        "another-secret-key-of-32-characters!",
    )
    expired = jwt.encode(
        {"sub": "thera", "uid": 1, "role": "therapist", "exp": time.time() - 5},
        live_server.signing_key(),
    )
    for token in (forged, expired, "not-a-jwt"):
        r = anonymous.get("/api/patients", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 401, token


def test_wrong_password_is_401(live_server: LiveServer) -> None:
    r = httpx.post(
        f"{live_server.base_url}/api/auth/token",
        data={"username": "thera", "password": "wrong password"},
    )
    assert r.status_code == 401


def test_roles(live_server: LiveServer) -> None:
    thera, resa, admin = (live_server.client(n) for n in ("thera", "resa", "admin"))
    patient_id = new_patient(thera)
    session = new_session(thera, patient_id)
    sid = session["id"]
    # therapists may not tune the controller or manage users
    r = thera.patch(f"/api/sessions/{sid}/controller", json={"horizon": 12})
    assert r.status_code == 403 and "researcher" in r.json()["detail"]
    assert thera.get("/api/users").status_code == 403
    assert resa.get("/api/users").status_code == 403
    # ... nor send controller parameters or α beyond clinical bounds at creation
    r = thera.post(
        "/api/sessions",
        json={"patient_id": patient_id, "controller": {"kind": "mpc", "horizon": 5}},
    )
    assert r.status_code == 403 and "controller.horizon" in r.json()["detail"]
    r = thera.patch(f"/api/sessions/{sid}/weights", json={"alpha": 5e5, "beta": 1.0})
    assert r.status_code == 422 and "100-100000" in r.json()["detail"]
    # researchers may, and every change is on record
    r = resa.patch(f"/api/sessions/{sid}/controller", json={"horizon": 12, "learning_rate": 0.5})
    assert r.status_code == 200, r.text
    assert r.json()["params"]["horizon"] == 12 and r.json()["kind"] == "mpc"
    assert (
        resa.patch(f"/api/sessions/{sid}/weights", json={"alpha": 5e5, "beta": 1.0}).status_code
        == 200
    )
    r = resa.patch(
        f"/api/sessions/{sid}/controller", json={"kind": "fixed", "stiffness_nm_per_rad": 40}
    )
    assert r.status_code == 200 and r.json()["kind"] == "fixed"
    assert thera.get(f"/api/sessions/{sid}").json()["controller"]["stiffness_nm_per_rad"] == 40
    # admins manage users
    name = unique_code("u")
    r = admin.post(
        "/api/users", json={"username": name, "role": "therapist", "password": "long enough pw"}
    )
    assert r.status_code == 201, r.text
    assert name in {u["username"] for u in admin.get("/api/users").json()}
    assert (
        admin.post(
            "/api/users", json={"username": name, "role": "therapist", "password": "long enough pw"}
        ).status_code
        == 409
    )


def test_bad_input_names_the_field_and_the_range(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    patient_id = new_patient(api)
    cases = [
        ("/api/patients", {"code": unique_code(), "height_m": 3.2}, "height_m", "0.5-2.5 m"),
        (
            "/api/patients",
            {"code": unique_code(), "affected_side": "up"},
            "affected_side",
            "left, right, both, none",
        ),
        ("/api/sessions", {"patient_id": patient_id, "speed_kmh": 9}, "speed_kmh", "0.5-6 km/h"),
        ("/api/sessions", {"patient_id": patient_id, "duration_s": 1}, "duration_s", "5-3600 s"),
        ("/api/sessions", {"patient_id": patient_id, "preset": "zombie"}, "preset", "healthy"),
        (
            "/api/sessions",
            {"patient_id": patient_id, "controller": {"kind": "pid"}},
            "controller.kind",
            "mpc",
        ),
        ("/api/sessions", {"patient_id": patient_id, "alpha": -1}, "alpha", "0-1e+09"),
    ]
    for path, body, field, allowed in cases:
        r = api.post(path, json=body)
        assert r.status_code == 422, (body, r.text)
        messages = " | ".join(e["msg"] for e in r.json()["detail"])
        assert field in messages and allowed in messages, messages
    # the core's own checks: weights on a controller without them, a short patient
    r = api.post(
        "/api/sessions",
        json={"patient_id": patient_id, "controller": {"kind": "fixed"}, "alpha": 1e3},
    )
    assert r.status_code == 422 and "no cost weights" in r.json()["detail"]
    short = new_patient(api, height_m=1.50)
    r = api.post("/api/sessions", json={"patient_id": short})
    assert r.status_code == 422 and "1.65-1.90 m" in r.json()["detail"]
    r = live_server.client("resa").patch(
        f"/api/sessions/{new_session(api, patient_id)['id']}/controller", json={"horizon": 0}
    )
    assert r.status_code == 422 and "controller.horizon" in r.json()["detail"]
    # nothing already stored was lost or changed
    assert api.get(f"/api/patients/{patient_id}").json()["height_m"] == 1.76


def test_unknown_ids_and_illegal_transitions(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    assert api.get("/api/sessions/999999").status_code == 404
    assert api.get("/api/patients/999999").status_code == 404
    assert api.post("/api/sessions/999999/start").status_code == 404
    assert api.post("/api/sessions", json={"patient_id": 999999}).status_code == 404
    sid = new_session(api, new_patient(api))["id"]
    for action in ("pause", "resume"):
        r = api.post(f"/api/sessions/{sid}/{action}")
        assert r.status_code == 409, (action, r.text)
    assert api.post(f"/api/sessions/{sid}/stop").json()["state"] == "aborted"  # never started
    for action in ("start", "stop", "pause"):
        assert api.post(f"/api/sessions/{sid}/{action}").status_code == 409, action
    assert (
        api.patch(f"/api/sessions/{sid}/weights", json={"alpha": 1e3, "beta": 1}).status_code == 409
    )
    code = api.get(f"/api/patients/{new_patient(api)}").json()["code"]
    assert api.post("/api/patients", json={"code": code}).status_code == 409


def test_socket_refuses_bad_tokens_and_sessions_not_running(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    sid = new_session(api, new_patient(api))["id"]
    for url, code in (
        (telemetry_url(live_server, sid, "bad-token"), 4401),
        (telemetry_url(live_server, sid, live_server.token("thera")), 4409),
        (telemetry_url(live_server, 999999, live_server.token("thera")), 4404),
        (telemetry_url(live_server, sid, live_server.token("thera"), rate_hz=5000), 4422),
    ):
        with open_socket(url) as ws, pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == code, url


def test_live_stiffness_increases_are_bounded(live_server: LiveServer) -> None:
    thera, resa = live_server.client("thera"), live_server.client("resa")
    sid = new_session(
        resa,
        new_patient(thera),
        controller={"kind": "fixed", "stiffness_nm_per_rad": 30, "damping_nms_per_rad": 2},
        alpha=None,
        beta=None,
    )["id"]
    start_running(thera, sid)
    try:
        time.sleep(0.5)
        r = resa.patch(f"/api/sessions/{sid}/controller", json={"stiffness_nm_per_rad": 80})
        assert r.status_code == 422, r.text
        assert "stiffness_nm_per_rad" in r.json()["detail"] and "0-20 N m/rad" in r.json()["detail"]
        assert (
            resa.patch(
                f"/api/sessions/{sid}/controller", json={"stiffness_nm_per_rad": 45}
            ).status_code
            == 200
        )
        time.sleep(0.2)
        assert (
            resa.patch(
                f"/api/sessions/{sid}/controller", json={"stiffness_nm_per_rad": 5}
            ).status_code
            == 200
        )
        params = thera.get(f"/api/sessions/{sid}").json()["controller"]
        assert params["stiffness_nm_per_rad"] == 5
    finally:
        thera.post(f"/api/sessions/{sid}/stop")


def test_a_researcher_switches_the_mpc_estimator_live_without_a_stiffness_jump(
    live_server: LiveServer,
) -> None:
    thera, resa = live_server.client("thera"), live_server.client("resa")
    sid = new_session(thera, new_patient(thera))["id"]
    start_running(thera, sid)
    url = telemetry_url(live_server, sid, live_server.token("resa"), rate_hz=200, control="false")
    try:
        with open_socket(url) as ws:
            before = [f for m in collect(ws, 2.0) for f in frames_of(m)]
            r = resa.patch(f"/api/sessions/{sid}/controller", json={"estimator": "kalman"})
            assert r.status_code == 200, r.text
            assert r.json()["kind"] == "mpc" and r.json()["params"]["estimator"] == "kalman"
            after = [f for m in collect(ws, 2.0) for f in frames_of(m)]
    finally:
        thera.post(f"/api/sessions/{sid}/stop")
    frames = before + after
    rate_limit = 200.0  # N m/rad/s, the MPC's default stiffness rate limit
    # the robot is transparent in stance (zero stiffness): the limit holds within each swing
    rates = [
        abs(b["joints"]["knee"]["k_robot_nm_per_rad"] - a["joints"]["knee"]["k_robot_nm_per_rad"])
        / (b["t"] - a["t"])
        for a, b in itertools.pairwise(frames)
        if a["gait_phase"] == b["gait_phase"] == "swing"
    ]
    swings_after = [f for f in after if f["gait_phase"] == "swing"]
    assert len(swings_after) > 20 and max(rates) <= 1.05 * rate_limit, "the stiffness jumped"
