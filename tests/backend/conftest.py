"""Helpers of the backend tests: the server itself is ``live_server`` (tests/conftest.py); the
coordinator's unit tests get a real store and audit writer (``store``, ``audit``) and no server."""

from __future__ import annotations

import itertools
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from backend.devserver import EXOTUTOR, PASSWORD, LiveServer, start_server, stop_server
from backend.estop import AuditWriter
from backend.security import Principal
from sessions.db import Database, open_database
from sessions.repository import audit_log, create_patient, create_user, get_user

__all__ = [
    "EXOTUTOR",
    "LiveServer",
    "add_member",
    "audit_actions",
    "new_patient",
    "new_session",
    "principal",
    "run_cli",
    "start_running",
    "start_server",
    "stop_server",
]

_codes = itertools.count(1)


def unique_code(prefix: str = "P") -> str:
    """A patient code no other test uses (the server is shared)."""
    return f"{prefix}{os.getpid()}-{next(_codes)}"


def new_patient(client: httpx.Client, **overrides: object) -> int:
    body = {
        "code": unique_code(),
        "birth_year": 1961,
        "height_m": 1.76,
        "mass_kg": 82.0,
        "affected_side": "left",
        "notes": "stroke 2025, left hemiparesis",
        **overrides,
    }
    r = client.post("/api/patients", json=body)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def new_session(client: httpx.Client, patient_id: int, **overrides: object) -> dict[str, object]:
    body = {
        "patient_id": patient_id,
        "preset": "moderate",
        "exoskeleton": "knee",
        "controller": {"kind": "mpc"},
        "alpha": 1.5e4,
        "beta": 1.0,
        "speed_kmh": 1.9,
        "duration_s": 120.0,
        **overrides,
    }
    body = {k: v for k, v in body.items() if v is not None}
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def start_running(
    client: httpx.Client, session_id: int, timeout_s: float = 90.0
) -> dict[str, object]:
    """Start a session and wait until its loop ticks: the start answers ``starting`` at once
    and the session turns ``running`` by itself."""
    r = client.post(f"/api/sessions/{session_id}/start")
    assert r.status_code == 200, r.text
    assert r.json()["state"] in ("starting", "running"), r.text
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = client.get(f"/api/sessions/{session_id}").json()
        if body["state"] != "starting":
            assert body["state"] == "running", body
            return body
        time.sleep(0.05)
    raise AssertionError(f"session {session_id} still starting after {timeout_s} s")


def run_cli(server: LiveServer, *args: str, password: bool = False) -> str:
    """Run ``exotutor ARGS`` against the server's store (its environment); its output."""
    done = subprocess.run(
        [EXOTUTOR, *args],
        input=PASSWORD + "\n" if password else None,
        env=server.env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, (args, done.stderr)
    return done.stdout + done.stderr


def add_member(server: LiveServer, name: str, role: str, *sites: str) -> None:
    """Add a user with the real CLI, a member of ``sites`` (``NAME`` or ``NAME:ROLE``)."""
    flags = [a for s in sites for a in ("--site", s)]
    run_cli(server, "users", "add", name, "--role", role, *flags, "--password-stdin", password=True)


# -- the coordinator's unit tests: a real store and audit writer, no server ----------------


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Database]:
    """A real SQLite store in ``tmp_path`` at the newest schema, with a therapist ``thera``,
    a researcher ``res`` and a patient ``P1``."""
    database = open_database(f"sqlite:///{tmp_path / 'exotutor.sqlite3'}")
    with database.transaction() as db:
        create_user(db, "thera", "therapist", "a long enough password")
        create_user(db, "res", "researcher", "a long enough password")
        create_patient(db, "P1", height_m=1.76, mass_kg=82.0, affected_side="left")
    yield database
    database.close()


@pytest.fixture
def audit(store: Database) -> Iterator[AuditWriter]:
    writer = AuditWriter(store, retry_s=0.01).start()
    yield writer
    writer.close()


def principal(store: Database, username: str) -> Principal:
    """The caller ``username`` of the ``store`` fixture, as a token would name it."""
    with store.session() as db:
        user = get_user(db, username)
        return Principal(user.id, user.username, user.role)


def audit_actions(store: Database, writer: AuditWriter) -> list[tuple[str, str, str]]:
    """(actor, action, subject) of every audit record, once the writer has written them."""
    assert writer.flush(10.0)
    with store.session() as db:
        return [(r.actor, r.action, r.subject) for r in audit_log(db)]
