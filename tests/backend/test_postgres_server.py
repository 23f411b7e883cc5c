"""The server on PostgreSQL (EXOTUTOR_DATABASE_URL): a recorded session, live and reported."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sessions.db import open_database
from sessions.repository import get_session
from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url
from tests.postgres import PostgresServer


@pytest.fixture(scope="module")
def pg_live_server(
    postgres_server: PostgresServer, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    env = {
        "EXOTUTOR_DATABASE_URL": postgres_server.new_database(),
        "EXOTUTOR_VISER_ENABLED": "false",
    }
    server = start_server(Path(tmp_path_factory.mktemp("pg")), env)
    try:
        yield server
    finally:
        stop_server(server)


def test_a_session_on_postgresql(pg_live_server: LiveServer) -> None:
    server = pg_live_server
    server.add_user("pg-thera", "therapist")
    api = server.client("pg-thera")
    sid = new_session(api, new_patient(api), duration_s=60.0)["id"]
    start_running(api, sid)
    with open_socket(telemetry_url(server, sid, server.token("pg-thera"))) as ws:
        frames = [f for m in collect(ws, 2.0) for f in frames_of(m)]
    assert (
        api.patch(f"/api/sessions/{sid}/weights", json={"alpha": 2e4, "beta": 1.0}).status_code
        == 200
    )
    assert api.post(f"/api/sessions/{sid}/stop").json()["state"] == "completed"
    assert len(frames) >= 40
    time.sleep(0.2)
    summary = api.get(f"/api/sessions/{sid}/report.json").json()
    assert summary["session"]["recorded_frames"] >= 200
    database = open_database(server.env["EXOTUTOR_DATABASE_URL"], migrate=False, recover=False)
    try:  # the rows are in PostgreSQL, as the server wrote them
        assert database.engine.dialect.name == "postgresql"
        with database.session() as db:
            stored = get_session(db, sid)
            assert stored.state == "completed"
            assert stored.recorded_frames == summary["session"]["recorded_frames"]
    finally:
        database.close()
    assert ("alpha", 2e4) in [
        (c["parameter"], c["new_value"]) for c in summary["parameter_changes"]
    ]
