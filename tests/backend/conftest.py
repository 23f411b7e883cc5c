"""A real exotutor server for the backend tests: ``exotutor serve`` under uvicorn on loopback.

One server per test module's request (``live_server``, session-scoped: starting it and its
loops takes seconds), on a free port, with its own SQLite database in a temporary data
directory and the 3D view on a free port. Users are added with the real CLI
(``exotutor users add --password-stdin``), clients are real HTTP (httpx) and WebSocket
(websockets) clients.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import httpx
import pytest

from backend.devserver import EXOTUTOR, LiveServer, start_server, stop_server

__all__ = ["EXOTUTOR", "LiveServer", "new_patient", "new_session", "start_server", "stop_server"]

_codes = itertools.count(1)


def unique_code(prefix: str = "P") -> str:
    """A patient code no other test uses (the server is shared)."""
    return f"{prefix}{os.getpid()}-{next(_codes)}"


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("server")
    server = start_server(tmp)
    for name, role in (("thera", "therapist"), ("resa", "researcher"), ("admin", "admin")):
        server.add_user(name, role)
    try:
        yield server
    finally:
        stop_server(server)  # its log stays in pytest's temporary directory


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
