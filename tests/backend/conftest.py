"""Helpers of the backend tests; the server itself is ``live_server`` (tests/conftest.py)."""

from __future__ import annotations

import itertools
import os
import time

import httpx

from backend.devserver import EXOTUTOR, LiveServer, start_server, stop_server

__all__ = [
    "EXOTUTOR",
    "LiveServer",
    "new_patient",
    "new_session",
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
