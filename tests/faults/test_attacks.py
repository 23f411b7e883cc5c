"""What an attacker or a careless script tries: a login flood, a foreign page, a revoked
token, a huge body, a torque limit raised past the installation's, a burst of live changes; and
that account changes and reads of patient data are on the audit log."""

from __future__ import annotations

import json
import multiprocessing
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from backend.devserver import PASSWORD, start_server, stop_server
from tests.backend.wsclient import telemetry_url
from tests.faults.conftest import (
    LiveServer,
    add_users,
    new_patient,
    new_session,
    reset_estop,
    start_running,
    torque_rows,
)


def login_flood(base_url: str, total: int = 300, clients: int = 40) -> list[int]:
    """``total`` wrong-password logins from ``clients`` at once; their status codes.

    Run it in a process of its own (as an attacker's machine would be): measuring the
    e-stop from the same process would measure this process's own GIL queue.
    """

    def bad_login(i: int) -> int:
        name = ("thera", "resa", "nobody", f"ghost{i % 7}")[i % 4]
        with httpx.Client(base_url=base_url, timeout=60) as c:
            r = c.post("/api/auth/token", data={"username": name, "password": f"wrong-{i}"})
        return r.status_code

    with ThreadPoolExecutor(max_workers=clients) as pool:
        return list(pool.map(bad_login, range(total)))


def _flood_into(base_url: str, out: Any) -> None:
    out.put(login_flood(base_url))


def test_a_login_flood_gives_no_5xx_and_the_estop_stays_fast(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    flood = ctx.Process(target=_flood_into, args=(faults_server.base_url, results))
    flood.start()
    latencies: list[float] = []
    time.sleep(1.0)  # the flood is under way (the process imports, then hammers)
    while flood.is_alive() and len(latencies) < 400:
        started = time.perf_counter()
        r = api.post("/api/estop")
        latencies.append(time.perf_counter() - started)
        assert r.status_code == 200, r.text
        time.sleep(0.02)
    codes = results.get(timeout=120)
    flood.join(30)
    reset_estop(api)
    assert len(codes) == 300
    assert not [c for c in codes if c >= 500], sorted(set(codes))
    assert set(codes) <= {401, 429}
    assert 429 in codes  # the back-off and the few argon2 slots did act
    assert len(latencies) >= 10, "the flood was over before the e-stop was measured"
    p99 = statistics.quantiles(latencies, n=100)[98]
    # a gross stall bound only (the old server answered 500 after 5.2 s): the suite shares
    # 2 cores with everything else; benchmarks/bench_estop.py measures the figure
    assert p99 < 5.0, f"e-stop p99 {p99 * 1000:.0f} ms under the login flood"
    # a user nobody attacked logs in at once (the back-off is per name)
    r = httpx.post(
        f"{faults_server.base_url}/api/auth/token",
        data={"username": "admin", "password": PASSWORD},
    )
    assert r.status_code == 200, r.text
    # a name that keeps failing is held back, even with the right password
    url = f"{faults_server.base_url}/api/auth/token"
    statuses = [
        httpx.post(url, data={"username": "resa", "password": f"guess-{i}"}).status_code
        for i in range(8)
    ]
    assert 429 in statuses and not [c for c in statuses if c >= 500]
    r = httpx.post(url, data={"username": "resa", "password": PASSWORD})
    assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1


def test_a_foreign_origin_gets_no_socket_and_no_cors(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    sid = int(new_session(api, new_patient(api))["id"])
    start_running(api, sid)
    try:
        url = telemetry_url(faults_server, sid, faults_server.token("thera"))
        with (
            pytest.raises(ConnectionClosed) as refused,
            connect(url, origin="https://evil.example", open_timeout=30) as ws,
        ):
            ws.recv(timeout=10)
        assert refused.value.rcvd is not None and refused.value.rcvd.code == 4403
        own = faults_server.base_url
        with connect(url, origin=own, open_timeout=30) as ws:
            assert json.loads(ws.recv(timeout=10))
        r = httpx.options(
            f"{own}/api/patients",
            headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "GET"},
        )
        assert "access-control-allow-origin" not in r.headers
    finally:
        api.post(f"/api/sessions/{sid}/stop")


def test_tickets_are_single_use_and_a_revoked_token_closes_its_socket(
    faults_server: LiveServer,
) -> None:
    faults_server.add_user("temp1", "therapist")
    token = faults_server.token("temp1")
    api = httpx.Client(
        base_url=faults_server.base_url, headers={"Authorization": f"Bearer {token}"}, timeout=60
    )
    sid = int(new_session(api, new_patient(api))["id"])
    start_running(api, sid)
    try:
        ticket = api.post("/api/stream-tickets").json()["ticket"]
        url = f"{faults_server.ws_url}/ws/sessions/{sid}/telemetry?ticket={ticket}"
        with connect(url, open_timeout=30) as ws:
            assert json.loads(ws.recv(timeout=10))
            with (
                pytest.raises(ConnectionClosed) as second,  # the same ticket again
                connect(url, open_timeout=30) as again,
            ):
                again.recv(timeout=10)
            assert second.value.rcvd is not None and second.value.rcvd.code == 4401
            assert api.post("/api/auth/logout").status_code == 204
            started = time.monotonic()
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    ws.recv(timeout=10)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
            assert time.monotonic() - started < 8.0  # closed by the logout, not by a timeout
        assert api.get("/api/patients").status_code == 401  # the old token is dead
    finally:
        faults_server.client("thera").post(f"/api/sessions/{sid}/stop")


def test_a_disabled_user_is_out_at_once(faults_server: LiveServer) -> None:
    faults_server.add_user("temp2", "therapist")
    user = faults_server.client("temp2")
    assert user.get("/api/patients").status_code == 200
    admin = faults_server.client("admin")
    uid = next(u["id"] for u in admin.get("/api/users").json() if u["username"] == "temp2")
    assert admin.post(f"/api/users/{uid}/disable").json()["disabled"] is True
    assert user.get("/api/patients").status_code == 401
    r = httpx.post(
        f"{faults_server.base_url}/api/auth/token",
        data={"username": "temp2", "password": PASSWORD},
    )
    assert r.status_code == 401
    assert admin.post(f"/api/users/{uid}/enable").json()["disabled"] is False


def test_bodies_are_capped_before_they_are_read(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    big = b'{"code": "' + b"x" * (2 * 1024 * 1024) + b'"}'
    r = api.post("/api/patients", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "bytes" in r.text

    def chunks():
        for _ in range(40):
            yield b"x" * 65536

    r = api.post("/api/patients", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    # unauthenticated and huge: refused without being read either
    r = httpx.post(f"{faults_server.base_url}/api/patients", content=big)
    assert r.status_code == 413


def test_headers_of_a_dashboard_that_runs_no_inline_script(faults_server: LiveServer) -> None:
    r = httpx.get(f"{faults_server.base_url}/")
    csp = r.headers["content-security-policy"]
    script = next(d for d in csp.split(";") if d.strip().startswith("script-src"))
    assert "'unsafe-inline'" not in script and "frame-ancestors" in csp
    assert r.headers["x-content-type-options"] == "nosniff"
    r = faults_server.client("thera").get("/api/patients")
    assert r.headers["cache-control"] == "no-store"
    r = httpx.get(f"{faults_server.base_url}/api/health", headers={"Host": "evil.example"})
    assert r.status_code == 400  # not a host this server answers to


def test_live_changes_are_budgeted(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    sid = int(new_session(api, new_patient(api))["id"])
    start_running(api, sid)
    try:
        codes = []
        for i in range(25):
            r = api.patch(f"/api/sessions/{sid}/weights", json={"alpha": 1.4e4 + i, "beta": 1.0})
            codes.append(r.status_code)
            if r.status_code == 429:
                assert int(r.headers["retry-after"]) >= 1
        assert 200 in codes and 429 in codes and not [c for c in codes if c >= 500]
    finally:
        api.post(f"/api/sessions/{sid}/stop")


def test_installation_limits_can_be_lowered_never_raised(tmp_path: Path) -> None:
    server = add_users(
        start_server(
            tmp_path,
            {
                "EXOTUTOR_TORQUE_LIMIT_NM": '{"knee": 12}',
                "EXOTUTOR_STIFFNESS_MAX_NM_PER_RAD": "200",
            },
        )
    )
    try:
        resa = server.client("resa")
        patient = new_patient(resa)
        body = {
            "patient_id": patient,
            "preset": "severe",
            "exoskeleton": "knee",
            "controller": {"kind": "fixed", "stiffness_nm_per_rad": 150.0},
            "speed_kmh": 1.9,
            "duration_s": 60.0,
        }
        r = resa.post(
            "/api/sessions", json={**body, "scenario": {"exoskeleton": {"torque_limit_nm": 450}}}
        )
        assert r.status_code == 422
        assert "exoskeleton.torque_limit_nm" in r.text and "12" in r.text
        r = resa.post(
            "/api/sessions",
            json={**body, "controller": {"kind": "fixed", "stiffness_nm_per_rad": 250.0}},
        )
        assert r.status_code == 422 and "stiffness_nm_per_rad" in r.text and "200" in r.text
        lowered = resa.post(
            "/api/sessions", json={**body, "scenario": {"exoskeleton": {"torque_limit_nm": 8}}}
        )
        assert lowered.status_code == 201, lowered.text
        sid = int(resa.post("/api/sessions", json=body).json()["id"])
        start_running(resa, sid)
        time.sleep(2.0)
        r = resa.patch(f"/api/sessions/{sid}/controller", json={"stiffness_nm_per_rad": 260.0})
        assert r.status_code == 422 and "200" in r.text
        resa.post(f"/api/sessions/{sid}/stop")
        rows = torque_rows(resa, sid)
        assert rows and max(tau for _, tau in rows) <= 12.0 + 1e-6
        assert max(tau for _, tau in rows) > 6.0  # it did assist, up to the installation's limit
    finally:
        stop_server(server)


def test_the_3d_view_is_behind_the_login(faults_server: LiveServer) -> None:
    base = faults_server.base_url
    assert httpx.get(f"{base}/viewer/").status_code == 401
    with (
        pytest.raises(ConnectionClosed) as refused,
        connect(f"{faults_server.ws_url}/viewer/ws", open_timeout=30) as ws,
    ):
        ws.recv(timeout=10)
    assert refused.value.rcvd is not None and refused.value.rcvd.code == 4401
    api = faults_server.client("thera")
    reply = api.get("/api/viewer")
    body = reply.json()
    assert body["enabled"] and body["url"].startswith("/viewer/?websocket=ws://")
    cookie = reply.cookies.get("exotutor_viewer")
    assert cookie and "httponly" in reply.headers["set-cookie"].lower()
    page = httpx.get(f"{base}/viewer/", cookies={"exotutor_viewer": cookie})
    assert page.status_code == 200 and "<script" in page.text
    with connect(
        f"{faults_server.ws_url}/viewer/ws",
        additional_headers={"Cookie": f"exotutor_viewer={cookie}"},
        subprotocols=[f"viser-v{viser.__version__}"],  # what viser's own client offers
        open_timeout=30,
        max_size=None,
    ) as ws:
        assert ws.recv(timeout=10)  # viser's first messages, relayed


def test_account_changes_and_patient_data_reads_are_on_the_audit(
    faults_server: LiveServer,
) -> None:
    admin = faults_server.client("admin")
    r = admin.post(
        "/api/users", json={"username": "temp3", "role": "therapist", "password": PASSWORD}
    )
    assert r.status_code == 201, r.text
    uid = r.json()["id"]
    assert admin.put(f"/api/users/{uid}/role", json={"role": "researcher"}).status_code == 200
    assert admin.post(f"/api/users/{uid}/disable").status_code == 200
    assert admin.post(f"/api/users/{uid}/enable").status_code == 200
    r = admin.put(f"/api/users/{uid}/password", json={"password": PASSWORD + "!"})
    assert r.status_code == 200
    rows = admin.get("/api/admin/audit", params={"subject": "user temp3"}).json()
    assert [r["action"] for r in reversed(rows)] == [
        "user_add",
        "user_role",
        "user_disable",
        "user_enable",
        "user_password",
    ]
    assert {r["actor"] for r in rows} == {"admin"}
    role = next(r for r in rows if r["action"] == "user_role")
    assert role["details"].items() >= {"from": "therapist", "to": "researcher"}.items()
    assert PASSWORD not in str(rows)
    # a patient's data: who read which, once per look
    api = faults_server.client("thera")
    sid = int(new_session(api, new_patient(api))["id"])
    start_running(api, sid)
    time.sleep(1.0)
    assert api.post(f"/api/sessions/{sid}/stop").status_code == 200
    paths = {
        "report.json": f"/api/sessions/{sid}/report.json",
        "report.csv": f"/api/sessions/{sid}/report.csv",
        "telemetry.csv": f"/api/sessions/{sid}/telemetry.csv",
        "fhir": f"/api/sessions/{sid}/fhir",
        "summary": f"/api/sessions/{sid}/summary",
        "session": f"/api/sessions/{sid}",
    }
    for path in [*paths.values(), *paths.values()]:  # twice: the second adds no row
        r = api.get(path)
        assert r.status_code == 200, (path, r.text)
    # the rows are queued to the audit writer (the reads never wait for them): poll
    deadline = time.monotonic() + 15.0
    while True:
        reads = admin.get("/api/admin/audit", params={"action": "read", "session": sid}).json()
        if len(reads) >= len(paths) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    time.sleep(0.5)  # a duplicate row would have come by now
    reads = admin.get("/api/admin/audit", params={"action": "read", "session": sid}).json()
    assert sorted(r["details"]["what"] for r in reads) == sorted(paths)
    assert {r["actor"] for r in reads} == {"thera"} and all(r["at"] for r in reads)
    since = admin.get(
        "/api/admin/audit", params={"action": "read", "since": "2999-01-01T00:00:00"}
    ).json()
    assert since == []
