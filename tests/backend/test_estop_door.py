"""The e-stop's own HTTP door (:mod:`backend.estop_http`) against a real server: a press sent
there is set by the e-stop listener process, acknowledged by the running loop, and then
latched, made durable and audited once by the server, exactly as a press through the web
server; a forged token presses nothing."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from backend.devserver import LiveServer, start_server, stop_server
from backend.security import issue_token
from tests.backend.conftest import new_patient, new_session, start_running


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    live = start_server(tmp_path, {"EXOTUTOR_VISER_ENABLED": "false"})
    for name, role in (("thera", "therapist"), ("admin", "admin")):
        live.add_user(name, role)
    try:
        yield live
    finally:
        stop_server(live)


def _estop_rows(admin: httpx.Client) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = admin.get("/api/admin/audit", params={"action": "estop"}).json()
    return rows


def test_a_press_at_the_door_stops_the_loop_and_is_recorded_once(server: LiveServer) -> None:
    api, admin = server.client("thera"), server.client("admin")
    state = api.get("/api/estop").json()
    door = state["direct_url"]
    assert door is not None and not state["latched"]
    parts = urlsplit(door)
    assert parts.path == "/api/estop/direct" and parts.hostname == "127.0.0.1"
    assert parts.port != urlsplit(server.base_url).port  # not the web server's port

    csp = httpx.get(f"{server.base_url}/").headers["content-security-policy"]
    connect = next(d for d in csp.split(";") if d.strip().startswith("connect-src")).split()
    assert f"http://127.0.0.1:{parts.port}" in connect  # the page may post to the door

    session = int(new_session(api, new_patient(api), duration_s=120.0)["id"])
    start_running(api, session)

    forged = issue_token("a key that is not the server's, 32+ bytes long", 1, "eve", "admin", 60)
    for body in (forged, "", "token=" + forged):
        refused = httpx.post(door, content=body, headers={"Content-Type": "text/plain"})
        assert refused.status_code == 401, refused.text
    assert httpx.post(door.replace("/direct", "/other"), content="x").status_code == 404
    assert not api.get("/api/estop").json()["latched"]  # nothing pressed yet

    preflight = httpx.options(door, headers={"Origin": "https://elsewhere.example"})
    assert preflight.status_code == 204
    assert preflight.headers["access-control-allow-origin"] == "*"

    sent_ns = time.monotonic_ns()
    pressed = httpx.post(
        door, content=server.token("thera"), headers={"Content-Type": "text/plain"}
    )
    assert pressed.status_code == 200, pressed.text
    reply = pressed.json()
    assert reply["via"] == "direct" and reply["by"] == "thera" and reply["latched"]
    assert reply["sessions"] == [session]
    ack = reply["acknowledged"][str(session)]
    assert ack["estop"] is True and ack["generation"] == reply["generations"][str(session)]
    assert isinstance(reply["ticks"][str(session)], int)
    assert sent_ns <= reply["received_ns"] <= reply["set_ns"] <= ack["at_ns"]

    deadline = time.monotonic() + 10.0  # the server learns of it from the listener
    while not (state := api.get("/api/estop").json())["latched"]:
        assert time.monotonic() < deadline, state
        time.sleep(0.05)
    assert state["by"] == "thera"
    assert state["acknowledged"][str(session)]["generation"] == ack["generation"]
    while not (rows := _estop_rows(admin)):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)
    rows = _estop_rows(admin)
    assert isinstance(rows, list) and len(rows) == 1, rows  # one row per press
    assert rows[0]["actor"] == "thera" and rows[0]["details"]["via"] == "direct"  # type: ignore[index]

    again = httpx.post(
        door, headers={"Authorization": f"Bearer {server.token('thera')}"}
    )  # a second press is harmless: the word is a level
    assert again.status_code == 200 and again.json()["latched"]
    assert api.post("/api/estop/reset").status_code == 200
    assert not api.get("/api/estop").json()["latched"]
