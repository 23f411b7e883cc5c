"""Two servers on one PostgreSQL, each owning its devices: a session runs on its device's
server, the other shows it read-only, refuses to drive it (409 naming the owner) and sends
its e-stop on to the owner; with the owner down, the e-stop's reply names it as not reached.

Both are real ``exotutor serve`` processes on one real PostgreSQL, sharing the signing key."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed

from backend.estop_forward import forward, not_reached, send
from backend.fleet import Fleet, Peer
from backend.security import Principal
from backend.settings import Settings
from sessions.db import Database, open_database
from sessions.repository import audit_log
from sessions.servers import beat, list_servers, register_server
from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    run_cli,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import open_socket, telemetry_url
from tests.postgres import PostgresServer

KEY = "a-key-both-servers-share-0123456789"


@pytest.fixture(scope="module")
def wards(
    postgres_server: PostgresServer, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[LiveServer, LiveServer]]:
    """``ward-1`` (owns ``exo-a``) and ``ward-2`` (owns ``exo-b``), one database."""
    common = {
        "EXOTUTOR_DATABASE_URL": postgres_server.new_database(),
        "EXOTUTOR_SECRET_KEY": KEY,
        "EXOTUTOR_VISER_ENABLED": "false",
        "EXOTUTOR_STANDBY_LOOP": "false",
        "EXOTUTOR_PEER_TIMEOUT_S": "2.0",
    }
    one = start_server(
        Path(tmp_path_factory.mktemp("ward1")), {**common, "EXOTUTOR_SERVER_NAME": "ward-1"}
    )
    servers = [one]
    try:
        run_cli(one, "devices", "add", "exo-a", "--site", "default", "--plant", "sim",
                "--owner-host", "ward-1")  # fmt: skip
        run_cli(one, "devices", "add", "exo-b", "--site", "default", "--plant", "sim",
                "--owner-host", "ward-2")  # fmt: skip
        one.add_user("fleet-thera", "therapist")
        two = start_server(
            Path(tmp_path_factory.mktemp("ward2")), {**common, "EXOTUTOR_SERVER_NAME": "ward-2"}
        )
        servers.append(two)
        yield one, two
    finally:
        for server in servers:
            if server.process.poll() is None:
                stop_server(server)


def _wait(predicate: object, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError("condition not met in time")


def test_two_servers_share_one_postgresql(wards: tuple[LiveServer, LiveServer]) -> None:
    one, two = wards
    api1, api2 = one.client("fleet-thera"), two.client("fleet-thera")
    walker = new_patient(api1)
    sid = int(new_session(api1, walker, device="exo-a", duration_s=120.0)["id"])
    start_running(api1, sid)

    # ward-2 shows ward-1's session from the store, read-only
    seen = api2.get(f"/api/sessions/{sid}").json()
    assert seen["state"] == "running"
    assert (seen["read_only"], seen["server"], seen["server_url"]) == (True, "ward-1", one.base_url)
    assert seen["live"] is None
    assert sid in [s["id"] for s in api2.get("/api/sessions", params={"state": "live"}).json()]
    url = telemetry_url(two, sid, two.token("fleet-thera"))
    with open_socket(url) as ws, pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4409
    assert f"runs on server ward-1 {one.base_url}" in closed.value.rcvd.reason
    here = api1.get(f"/api/sessions/{sid}").json()
    assert (here["read_only"], here["server"]) == (False, "ward-1")
    # and refuses what needs the loop, naming the server that has it
    for action in ("pause", "stop"):
        refused = api2.post(f"/api/sessions/{sid}/{action}")
        assert refused.status_code == 409, refused.text
        assert "ward-1" in refused.json()["detail"] and one.base_url in refused.json()["detail"]
    weights = api2.patch(f"/api/sessions/{sid}/weights", json={"alpha": 2e4, "beta": 1.0})
    assert weights.status_code == 409 and "ward-1" in weights.json()["detail"]
    # a start on the wrong server: 409 naming the device's; the right one starts it
    other = int(new_session(api2, new_patient(api2), device="exo-a")["id"])
    refused = api2.post(f"/api/sessions/{other}/start")
    assert refused.status_code == 409, refused.text
    assert "ward-1" in refused.json()["detail"] and "exo-a" in refused.json()["detail"]
    assert api2.get(f"/api/sessions/{other}").json()["state"] == "created"
    on_b = int(new_session(api1, new_patient(api1), device="exo-b")["id"])
    refused = api1.post(f"/api/sessions/{on_b}/start")
    assert refused.status_code == 409 and "ward-2" in refused.json()["detail"]

    # the device's e-stop pressed on ward-2 stops the loop on ward-1 (not latched)
    devices = {d["name"]: d for d in api2.get("/api/devices").json()}
    assert devices["exo-a"]["session"] == sid and devices["exo-a"]["owner_host"] == "ward-1"
    pressed = api2.post(f"/api/devices/{devices['exo-a']['id']}/estop")
    assert pressed.status_code == 200, pressed.text
    reply = pressed.json()
    assert reply["not_reached"] == []
    assert reply["servers"]["ward-1"]["reached"] is True
    assert reply["servers"]["ward-1"]["sessions"] == [sid]
    live = api1.get(f"/api/sessions/{sid}").json()["live"]
    assert live["safety_state"] == "estop" and live["assistance_scale"] == 0.0
    assert api1.get("/api/estop").json()["latched"] is False

    # the global e-stop pressed on ward-2 latches ward-1 too, its loop acknowledging
    reply = api2.post("/api/estop").json()
    assert reply["latched"] is True and reply["not_reached"] == []
    forwarded = reply["servers"]["ward-1"]
    assert forwarded["reached"] is True and forwarded["sessions"] == [sid]
    state = api1.get("/api/estop").json()
    assert state["latched"] is True
    _wait(lambda: str(sid) in api1.get("/api/estop").json()["acknowledged"])
    live = api1.get(f"/api/sessions/{sid}").json()["live"]
    assert live["safety_state"] == "estop" and live["assistance_scale"] == 0.0

    # a press at ward-2's own e-stop door (the dashboard's) is sent on from a thread
    assert api1.post("/api/estop/reset").status_code == 200
    assert api1.get("/api/estop").json()["latched"] is False
    door = api2.get("/api/estop").json()["direct_url"]
    assert door, "ward-2 serves the e-stop door"
    token = two.token("fleet-thera")
    assert (
        httpx.post(door, content=token, headers={"Content-Type": "text/plain"}).status_code == 200
    )
    _wait(lambda: api1.get("/api/estop").json()["latched"])

    # one audit row per press and server, the forwarded one saying who sent it on
    database = open_database(one.env["EXOTUTOR_DATABASE_URL"], migrate=False, recover=False)

    def estop_rows() -> list[tuple[str, dict[str, object]]]:
        with database.session() as db:
            return [(r.subject, r.details) for r in audit_log(db) if r.action == "estop"]

    try:  # the audit is written after the reply
        _wait(lambda: len(estop_rows()) >= 6)
        time.sleep(0.3)  # no seventh
        rows = estop_rows()
    finally:
        database.close()
    forwarded = [d for _s, d in rows if d.get("forwarded_by") == "ward-2"]
    assert sorted(d["sessions"] for d in forwarded) == [[sid], [sid], [sid]]
    assert len(rows) == 6  # three presses on ward-2, each sent on to ward-1

    # a peer that does not take the sender's key says so, and the message says what to fix
    refused = send(Peer("ward-1", one.base_url), "/api/estop", "not-a-token", "ward-2", 2.0)
    assert refused["reached"] is False
    assert "401" in refused["error"] and "EXOTUTOR_SECRET_KEY" in refused["error"]

    # the admin sees both servers, their devices and heartbeats
    two.add_user("fleet-admin", "admin")
    listed = {s["name"]: s for s in two.client("fleet-admin").get("/api/admin/servers").json()}
    assert listed["ward-1"]["url"] == one.base_url and listed["ward-2"]["this"] is True
    # ward-1 started first on the empty database: its device `default` is its own
    assert listed["ward-1"]["devices"] == ["default", "exo-a"]
    assert listed["ward-2"]["devices"] == ["exo-b"]
    assert listed["ward-1"]["heartbeat_age_s"] < 30.0
    assert api2.get("/api/admin/servers").status_code == 403

    # ward-1 down: ward-2's e-stop still acts here and names ward-1 as not reached
    stop_server(one)
    with pytest.raises(httpx.HTTPError):
        httpx.get(f"{one.base_url}/api/health", timeout=1)
    started = time.monotonic()
    reply = api2.post("/api/estop").json()
    assert time.monotonic() - started < 5.0
    assert reply["latched"] is True
    assert reply["not_reached"] == ["ward-1"]
    assert reply["servers"]["ward-1"]["reached"] is False
    assert "not reached" in reply["servers"]["ward-1"]["error"]


def test_each_server_knows_its_peers_and_their_devices(store: Database) -> None:
    """On one store (SQLite here: registration only), a device's owner is this server, any
    server, or a peer with its URL; a server named by a device but never started has none."""
    one = Fleet(Settings(server_name="ward-1", port=8001), store).open()
    two = Fleet(Settings(server_name="ward-2", port=8002), store).open()
    renamed = Fleet(Settings(server_name="old-name", port=8001), store).open()
    try:
        one.refresh()
        two.refresh()
        assert one.owner(None) is None and one.owner("ward-1") is None
        peer = one.owner("ward-2")
        assert peer is not None and peer.url == "http://127.0.0.1:8002"
        assert [p.name for p in one.peers()] == ["ward-2"]  # not itself under an old name
        assert [p.name for p in two.peers()] == ["old-name", "ward-1"]
        missing = one.owner("ward-9")
        assert missing is not None and missing.url is None
        assert "never started" in missing.described()
    finally:
        for fleet in (one, two, renamed):
            fleet.close()


def test_a_peer_that_never_answers_is_named_within_the_timeout(store: Database) -> None:
    """A peer whose port accepts and then says nothing (a hung server) holds the reply no
    longer than the peer timeout: it is named as not reached."""
    fleet = Fleet(Settings(server_name="ward-2", port=8002, peer_timeout_s=0.3), store)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        peer = Peer("ward-9", f"http://127.0.0.1:{silent.getsockname()[1]}")
        started = time.monotonic()
        out = asyncio.run(
            forward(fleet, [peer], "/api/estop", KEY, Principal(1, "fleet-thera", "therapist"))
        )
        took = time.monotonic() - started
    assert took < 0.3 + 0.25 + 0.3
    assert not_reached(out) == ["ward-9"]
    assert out["ward-9"]["reached"] is False and out["ward-9"]["heartbeat_age_s"] is None
    assert "0.3" in out["ward-9"]["error"] or "0.55" in out["ward-9"]["error"]


def test_a_heartbeat_moves_and_a_lost_row_comes_back(store: Database) -> None:
    """``beat`` moves the server's heartbeat on, and registers it again if its row went
    missing (an admin's clean-up); a restart takes its row over with the new URL."""
    early = datetime(2026, 12, 24, 1, 0, tzinfo=UTC)
    with store.transaction() as db:
        register_server(db, "ward-1", "http://a:1", early)
    with store.transaction() as db:
        beat(db, "ward-1", "http://a:1", early + timedelta(seconds=5))
        beat(db, "ward-3", "http://c:3", early + timedelta(seconds=5))
    with store.session() as db:
        (one,) = [s for s in list_servers(db) if s.name == "ward-1"]
        assert (one.started_at, one.heartbeat_at) == (early, early + timedelta(seconds=5))
    with store.transaction() as db:
        register_server(db, "ward-1", "http://a:2", early + timedelta(seconds=9))
    with store.session() as db:
        rows = {s.name: (s.url, s.started_at, s.heartbeat_at) for s in list_servers(db)}
    assert rows["ward-1"] == (
        "http://a:2",
        early + timedelta(seconds=9),
        early + timedelta(seconds=9),
    )
    assert rows["ward-3"] == (
        "http://c:3",
        early + timedelta(seconds=5),
        early + timedelta(seconds=5),
    )
