"""Fault tests against a real server: its own processes, a real SQLite file, real sockets.

Each module starts the servers it needs (``faults_server``: one per module, plain settings)
so that a latched e-stop or a locked database in one test cannot leak into another suite.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from backend.devserver import LiveServer, start_server, stop_server
from tests.backend.conftest import new_patient, new_session, start_running

DT_S = 1.0 / 200.0
__all__ = [
    "DT_S",
    "LiveServer",
    "new_patient",
    "new_session",
    "reset_estop",
    "start_running",
    "torque_rows",
    "wait_state",
]


def add_users(server: LiveServer) -> LiveServer:
    for name, role in (("thera", "therapist"), ("resa", "researcher"), ("admin", "admin")):
        server.add_user(name, role)
    return server


@pytest.fixture(scope="module")
def faults_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = add_users(start_server(Path(tmp_path_factory.mktemp("faults"))))
    try:
        yield server
    finally:
        stop_server(server)


def reset_estop(api: httpx.Client) -> None:
    r = api.post("/api/estop/reset")
    assert r.status_code == 200, r.text


def wait_state(
    api: httpx.Client, session_id: int, states: set[str], timeout_s: float = 60.0
) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = api.get(f"/api/sessions/{session_id}").json()
        if body["state"] in states:
            return body
        time.sleep(0.05)
    raise AssertionError(f"session {session_id} not in {states} after {timeout_s} s")


def torque_rows(api: httpx.Client, session_id: int) -> list[tuple[int, float]]:
    """(loop tick, largest |commanded torque| over the joints) of every recorded frame."""
    r = api.get(f"/api/sessions/{session_id}/telemetry.csv")
    assert r.status_code == 200, r.text
    reader = csv.DictReader(io.StringIO(r.text))
    out = []
    for row in reader:
        tick = round(float(row["t_s"]) / DT_S)
        tau = max(abs(float(row[f"tau_command_nm[{j}]"])) for j in ("hip", "knee", "ankle"))
        out.append((tick, tau))
    return out
