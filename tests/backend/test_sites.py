"""Sites: a therapist or researcher of another site gets 404 (or 403) for every route of the
API that names a patient's data, generated from the server's own OpenAPI schema so that a new
route is covered the day it is added; the walk-through's cross-therapist attempts one by one;
researchers' view of free text; site admins; and the audit of account changes and reads.

One server of its own (its sites would disturb the shared ``live_server``'s users), with its
users added by the real CLI.
"""

from __future__ import annotations

import re
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from backend.devserver import PASSWORD
from tests.backend.conftest import (
    EXOTUTOR,
    LiveServer,
    add_member,
    new_patient,
    new_session,
    run_cli,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import open_socket, request, telemetry_url

EXEMPT: dict[tuple[str, str], str] = {
    ("POST", "/api/auth/token"): "the login: no caller yet",
    ("POST", "/api/auth/logout"): "one's own account",
    ("POST", "/api/auth/password"): "one's own account",
    ("GET", "/api/auth/me"): "one's own account and sites",
    ("POST", "/api/stream-tickets"): "one's own tickets; the socket they open is scoped",
    ("GET", "/api/presets"): "a catalogue, no patient in it",
    ("GET", "/api/controllers"): "a catalogue, no patient in it",
    ("GET", "/api/reference/normal"): "a healthy reference subject, no patient",
    ("GET", "/api/health"): "public liveness, counts only",
    ("GET", "/api/viewer"): "the 3D view's address; names only a session the caller may see",
    ("POST", "/api/estop"): "safety: anyone may stop every session",
    ("GET", "/api/estop"): "the global latch's state",
    ("POST", "/api/estop/reset"): "the global latch only; each session stays paused",
    ("POST", "/api/patients"): "creates in the caller's own site (a site elsewhere is a 422)",
}
"""Routes that are not per-patient, each with why (kept short on purpose)."""
LISTS = {("GET", "/api/patients"), ("GET", "/api/sessions"), ("GET", "/api/devices")}
"""Routes that answer 200 with a list that must hold nothing of the other site."""


@dataclass
class Clinic:
    server: LiveServer
    patient_id: int
    session_id: int
    running_id: int
    ended_id: int
    job_id: str
    user_id: int
    plan_id: int
    device_id: int
    """The site ``default``'s device (the one the server made at its first start)."""

    def client(self, name: str) -> httpx.Client:
        return self.server.client(name)


def wait_for(check: Any, timeout_s: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        time.sleep(0.1)
    raise AssertionError("not seen in time")


@pytest.fixture(scope="module")
def clinic(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Clinic]:
    server = start_server(tmp_path_factory.mktemp("sites"))
    try:
        add_member(server, "boss", "admin")  # one site yet: default, without --site
        run_cli(server, "sites", "add", "ward-b")
        add_member(server, "anna", "therapist", "default")
        add_member(server, "rhea", "researcher", "default")
        add_member(server, "rex", "researcher", "default:therapist")
        add_member(server, "bob", "therapist", "ward-b")
        add_member(server, "rob", "researcher", "ward-b")
        add_member(server, "sue", "therapist", "ward-b:admin")
        anna = server.client("anna")
        pid = new_patient(anna)
        sid = int(new_session(anna, pid)["id"])
        running = int(new_session(anna, pid)["id"])
        code = anna.get(f"/api/patients/{pid}").json()["code"]
        out = run_cli(
            server, "sessions", "simulate", "--patient", code, "--steps", "4", "--seed", "1"
        )
        ended = int(re.search(r"session (\d+) recorded", out).group(1))  # type: ignore[union-attr]
        start_running(anna, running)
        job = server.client("rhea").post(f"/api/sessions/{ended}/replay", json={})
        assert job.status_code == 202, job.text
        users = server.client("boss").get("/api/users").json()
        anna_id = next(u["id"] for u in users if u["username"] == "anna")
        plan = anna.get(f"/api/patients/{pid}/plan")
        assert plan.status_code == 200, plan.text
        device_id = next(d["id"] for d in anna.get("/api/devices").json() if d["name"] == "default")
        yield Clinic(
            server,
            pid,
            sid,
            running,
            ended,
            job.json()["id"],
            anna_id,
            int(plan.json()["id"]),
            device_id,
        )
    finally:
        stop_server(server)


def _fill(path: str, c: Clinic) -> str:
    values = {
        "patient_id": c.patient_id,
        "session_id": c.running_id,
        "other_id": c.ended_id,
        "user_id": c.user_id,
        "job_id": c.job_id,
        "plan_id": c.plan_id,
        "device_id": c.device_id,
    }

    def value(match: re.Match[str]) -> str:
        name = match.group(1)
        assert name in values, f"{path}: no real id for the path parameter {name!r}"
        return str(values[name])

    return re.sub(r"\{(\w+)\}", value, path)


def _walk(c: Clinic, name: str) -> None:
    schema = httpx.get(f"{c.server.base_url}/openapi.json").json()
    client = c.client(name)
    routes = [(m.upper(), p) for p, ops in schema["paths"].items() for m in ops]
    assert len(routes) > 40, routes  # the whole API, not a few
    walked = []
    for method, path in routes:
        if (method, path) in EXEMPT:
            continue
        body = {"patient_id": c.patient_id} if (method, path) == ("POST", "/api/sessions") else {}
        r = client.request(method, _fill(path, c), json=body if method != "GET" else None)
        if (method, path) in LISTS:
            assert r.status_code == 200, (method, path, r.text)
            assert all(x.get("id") != c.patient_id for x in r.json() if "code" in x), path
            assert all(x.get("patient_id") != c.patient_id for x in r.json()), path
            assert all(x.get("id") != c.device_id for x in r.json() if "plant" in x), path
            continue
        assert r.status_code in (403, 404), (name, method, path, r.status_code, r.text[:200])
        if r.status_code == 404:  # the same answer as an id that does not exist
            assert "does not exist" in r.json()["detail"], (method, path, r.text)
        walked.append((method, path))
    assert len(walked) >= len(routes) - len(EXEMPT) - len(LISTS)
    schema_routes = set(routes)
    assert set(EXEMPT) <= schema_routes, set(EXEMPT) - schema_routes  # no stale exemption


def test_exemptions_are_few_and_each_has_a_reason() -> None:
    assert len(EXEMPT) <= 15
    assert all(len(reason) > 10 for reason in EXEMPT.values())
    assert not any("{" in path for _, path in EXEMPT), (
        "a route naming an id is per-patient: it is never exempt"
    )


def test_every_route_refuses_a_therapist_of_another_site(clinic: Clinic) -> None:
    _walk(clinic, "bob")


def test_every_route_refuses_a_researcher_of_another_site(clinic: Clinic) -> None:
    _walk(clinic, "rob")


def test_the_cross_therapist_attempts_all_get_404(clinic: Clinic) -> None:
    c, bob = clinic, clinic.client("bob")
    pid, sid, run, ended = c.patient_id, c.session_id, c.running_id, c.ended_id
    attempts = [
        ("GET", f"/api/patients/{pid}", None),
        ("PATCH", f"/api/patients/{pid}", {"notes": "rewritten"}),
        ("GET", f"/api/patients/{pid}/progress", None),
        ("GET", f"/api/sessions/{ended}", None),
        ("GET", f"/api/sessions/{ended}/summary", None),
        ("GET", f"/api/sessions/{ended}/report.pdf", None),
        ("GET", f"/api/sessions/{ended}/report-technical.pdf", None),
        ("GET", f"/api/sessions/{ended}/report.csv", None),
        ("GET", f"/api/sessions/{ended}/report.json", None),
        ("GET", f"/api/sessions/{ended}/telemetry.csv", None),
        ("GET", f"/api/sessions/{ended}/telemetry.mcap", None),
        ("GET", f"/api/sessions/{ended}/fhir", None),
        ("PATCH", f"/api/sessions/{ended}/notes", {"notes": "rewritten"}),
        ("POST", f"/api/sessions/{ended}/signoff", None),
        ("DELETE", f"/api/sessions/{sid}", None),
        ("POST", f"/api/sessions/{sid}/start", None),
        ("PATCH", f"/api/sessions/{run}/weights", {"alpha": 1e5, "beta": 1.0}),
        ("POST", f"/api/sessions/{run}/pause", None),
        ("POST", f"/api/sessions/{run}/stop", None),
    ]
    for method, path, body in attempts:
        r = bob.request(method, path, json=body)
        assert r.status_code == 404, (method, path, r.status_code, r.text[:200])
    # the 20th: taking control over the telemetry socket (closed as for an unknown session)
    token = c.server.token("bob")
    url = telemetry_url(c.server, run, token, take_control="true")
    with open_socket(url) as ws, pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4404
    # nothing happened: the session still runs, the notes and the record are anna's
    anna = c.client("anna")
    assert anna.get(f"/api/sessions/{run}").json()["state"] == "running"
    assert anna.get(f"/api/sessions/{sid}").json()["state"] == "created"
    assert anna.get(f"/api/patients/{pid}").json()["notes"] == "stroke 2025, left hemiparesis"
    assert anna.get(f"/api/sessions/{ended}/summary").json()["notes"] == ""
    assert bob.get("/api/viewer").json().get("session_id") in (None, 0)


def test_researchers_see_free_text_only_as_therapist_members(clinic: Clinic) -> None:
    pid, ended = clinic.patient_id, clinic.ended_id
    anna, rhea, rex = (clinic.client(n) for n in ("anna", "rhea", "rex"))
    assert anna.patch(f"/api/sessions/{ended}/notes", json={"notes": "tired"}).status_code == 200
    assert rhea.get(f"/api/patients/{pid}").json()["notes"] == ""
    assert rhea.get(f"/api/sessions/{ended}/summary").json()["notes"] == ""
    r = rhea.patch(f"/api/sessions/{ended}/notes", json={"notes": "x"})
    assert r.status_code == 403 and "notes" in r.json()["detail"]
    assert rhea.get(f"/api/sessions/{ended}").status_code == 200  # her site's session
    assert rhea.get(f"/api/sessions/{ended}/report.csv").status_code == 200
    r = rhea.get(f"/api/sessions/{ended}/report.pdf")  # the notes are printed in it
    assert r.status_code == 403 and "notes" in r.json()["detail"]
    procedures = [
        e["resource"]
        for e in rhea.get(f"/api/sessions/{ended}/fhir").json()["entry"]
        if e["resource"]["resourceType"] == "Procedure"
    ]
    assert procedures and all("note" not in p for p in procedures)
    fhir = rex.get(f"/api/sessions/{ended}/fhir").json()["entry"]
    assert any(e["resource"].get("note") == [{"text": "tired"}] for e in fhir)
    assert rex.get(f"/api/patients/{pid}").json()["notes"] == "stroke 2025, left hemiparesis"
    assert rex.get(f"/api/sessions/{ended}/summary").json()["notes"] == "tired"


def test_a_new_patient_goes_to_the_creators_site(clinic: Clinic) -> None:
    boss, bob = clinic.client("boss"), clinic.client("bob")
    body = {"code": f"PB-{time.monotonic_ns()}"}
    r = bob.post("/api/patients", json=body)
    assert r.status_code == 201 and r.json()["site"] == "ward-b", r.text
    r = bob.post("/api/patients", json={"code": "PB-x1", "site": "default"})
    assert r.status_code == 422 and "site" in r.json()["detail"], r.text
    r = boss.post("/api/patients", json={"code": "PB-x2"})  # two sites: which one?
    assert r.status_code == 422 and "site" in r.json()["detail"], r.text
    r = boss.post("/api/patients", json={"code": "PB-x3", "site": "ward-b"})
    assert r.status_code == 201 and r.json()["site"] == "ward-b"
    assert clinic.client("anna").get(f"/api/patients/{r.json()['id']}").status_code == 404


def test_a_site_admin_manages_her_sites_users_only(clinic: Clinic) -> None:
    sue, boss = clinic.client("sue"), clinic.client("boss")
    assert [s["name"] for s in sue.get("/api/sites").json()] == ["ward-b"]
    assert {s["name"] for s in boss.get("/api/sites").json()} == {"default", "ward-b"}
    assert sue.post("/api/sites", json={"name": "ward-c"}).status_code == 403
    names = {u["username"] for u in sue.get("/api/users").json()}
    assert names == {"bob", "rob", "sue"}
    anna = clinic.user_id
    assert sue.put(f"/api/users/{anna}/sites", json=["ward-b"]).status_code == 404
    assert sue.post(f"/api/users/{anna}/disable").status_code == 404
    r = sue.post(
        "/api/users",
        json={"username": "bea", "role": "therapist", "password": PASSWORD},
    )
    assert r.status_code == 201 and r.json()["sites"] == {"ward-b": "member"}, r.text
    bea = r.json()["id"]
    r = sue.put(f"/api/users/{bea}/sites", json=["ward-b", "default"])
    assert r.status_code == 422 and "sites" in r.json()["detail"]
    r = sue.put(f"/api/users/{bea}/role", json={"role": "admin"})
    assert r.status_code == 403
    r = boss.put(f"/api/users/{bea}/sites", json=["default", {"site": "ward-b", "role": "admin"}])
    assert r.json()["sites"] == {"default": "member", "ward-b": "admin"}, r.text
    # a site admin's audit log: her sites' rows only
    rows = sue.get("/api/admin/audit", params={"limit": 500}).json()
    subjects = {r["subject"] for r in rows}
    assert "user bea" in subjects
    assert "user anna" not in subjects and f"patient {clinic.patient_id}" not in subjects
    assert clinic.client("bob").get("/api/admin/audit").status_code == 403


def test_account_changes_and_reads_are_audited(clinic: Clinic) -> None:
    boss, anna = clinic.client("boss"), clinic.client("anna")
    server = clinic.server
    run_cli(server, "users", "add", "cleo", "--role", "therapist", "--site", "ward-b",
        "--password-stdin", password=True)  # fmt: skip
    run_cli(server, "users", "sites", "cleo", "--add", "default", "--remove", "ward-b")
    run_cli(server, "users", "role", "cleo", "--role", "researcher")
    run_cli(server, "users", "disable", "cleo")
    rows = boss.get("/api/admin/audit", params={"subject": "user cleo"}).json()
    actions = sorted(r["action"] for r in rows)
    assert actions == ["user_add", "user_disable", "user_role", "user_sites"]
    added = next(r for r in rows if r["action"] == "user_add")
    assert added["details"]["sites"] == {"ward-b": "member"}
    assert all(r["actor"].endswith("(cli)") for r in rows)
    r = boss.post("/api/users", json={"username": "dora", "role": "therapist",
                                      "password": PASSWORD, "sites": ["default"]})  # fmt: skip
    dora = r.json()["id"]
    boss.put(f"/api/users/{dora}/role", json={"role": "researcher"})
    boss.put(f"/api/users/{dora}/sites", json=["ward-b"])
    boss.post(f"/api/users/{dora}/disable")
    rows = boss.get("/api/admin/audit", params={"subject": "user dora"}).json()
    assert sorted(r["action"] for r in rows) == [
        "user_add",
        "user_disable",
        "user_role",
        "user_sites",
    ]
    moved = next(r for r in rows if r["action"] == "user_sites")
    assert moved["details"]["from"] == {"default": "member"}
    assert moved["details"]["to"] == {"ward-b": "member"}
    # reads of a patient's data: who, what, when
    pid, ended = clinic.patient_id, clinic.ended_id
    anna.get(f"/api/patients/{pid}")
    anna.get(f"/api/patients/{pid}/progress")
    anna.get(f"/api/sessions/{ended}/report.json")
    with open_socket(telemetry_url(server, clinic.running_id, server.token("anna"))) as ws:
        ws.recv(timeout=10)

    def reads() -> set[tuple[str, str]]:
        rows = boss.get("/api/admin/audit", params={"action": "read", "user": "anna"}).json()
        return {(r["subject"], r["details"]["what"]) for r in rows}

    wanted = {
        (f"patient {pid}", "patient"),
        (f"patient {pid}", "progress"),
        (f"session {ended}", "report.json"),
        (f"session {clinic.running_id}", "telemetry socket"),
    }
    wait_for(lambda: wanted <= reads())
    assert {"site_add"} <= {r["action"] for r in boss.get("/api/admin/audit").json()}


def test_one_audit_row_per_estop_press(clinic: Clinic) -> None:
    anna, boss = clinic.client("anna"), clinic.client("boss")

    def presses() -> int:
        return len(boss.get("/api/admin/audit", params={"action": "estop"}).json())

    before = presses()
    assert anna.post("/api/estop").status_code == 200
    with open_socket(
        telemetry_url(clinic.server, clinic.running_id, clinic.server.token("anna"))
    ) as ws:
        assert request(ws, {"type": "estop"})["of"] == "estop"
    wait_for(lambda: presses() >= before + 2)
    time.sleep(1.0)  # a second row of either press would be written by now
    assert presses() == before + 2
    assert anna.post("/api/estop/reset").status_code == 200


def test_cli_sites_list(clinic: Clinic) -> None:
    import json

    out = run_cli(clinic.server, "sites", "list", "--json")
    sites = {s["name"]: s for s in json.loads(out[: out.rindex("]") + 1])}
    assert set(sites) == {"default", "ward-b"} and sites["default"]["patients"] >= 1
    # two sites: a new user's must be named
    done = subprocess.run(
        [EXOTUTOR, "users", "add", "vic", "--role", "therapist", "--password-stdin"],
        input=PASSWORD + "\n",
        env=clinic.server.env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0 and "--site" in done.stderr and "ward-b" in done.stderr
    assert "vic" not in run_cli(clinic.server, "users", "list")
