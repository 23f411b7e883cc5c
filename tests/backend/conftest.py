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
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

EXOTUTOR = str(Path(sys.executable).with_name("exotutor"))
PASSWORD = "correct horse battery"
_codes = itertools.count(1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def unique_code(prefix: str = "P") -> str:
    """A patient code no other test uses (the server is shared)."""
    return f"{prefix}{os.getpid()}-{next(_codes)}"


@dataclass
class LiveServer:
    base_url: str
    ws_url: str
    env: dict[str, str]
    process: subprocess.Popen[bytes]
    log_path: Path
    tokens: dict[str, str] = field(default_factory=dict)

    def add_user(self, name: str, role: str, password: str = PASSWORD) -> None:
        """Add a user with the real CLI, against the server's database."""
        done = subprocess.run(
            [EXOTUTOR, "users", "add", name, "--role", role, "--password-stdin"],
            input=password + "\n",
            env=self.env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr

    def token(self, name: str, password: str = PASSWORD) -> str:
        if name not in self.tokens:
            r = httpx.post(
                f"{self.base_url}/api/auth/token",
                data={"username": name, "password": password},
                timeout=30,
            )
            assert r.status_code == 200, r.text
            self.tokens[name] = r.json()["access_token"]
        return self.tokens[name]

    def client(self, name: str | None = None) -> httpx.Client:
        """An HTTP client, logged in as ``name`` (None: anonymous)."""
        headers = {} if name is None else {"Authorization": f"Bearer {self.token(name)}"}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=60)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def _wait_healthy(url: str, process: subprocess.Popen[bytes], log: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited with {process.returncode}:\n{log.read_text()}")
        try:
            if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the server did not come up in {timeout_s} s:\n{log.read_text()}")


def start_server(tmp: Path, extra_env: dict[str, str] | None = None) -> LiveServer:
    port = free_port()
    env = {
        **os.environ,
        "EXOTUTOR_DATA_DIR": str(tmp / "data"),
        "EXOTUTOR_PORT": str(port),
        "EXOTUTOR_VISER_PORT": "0",
        "EXOTUTOR_LINK_LOSS_POLICY": "hold",
        **(extra_env or {}),
    }
    env.pop("EXOTUTOR_DATABASE_URL", None)
    log = tmp / "server.log"
    with log.open("wb") as out:
        process = subprocess.Popen(
            [
                EXOTUTOR,
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--log-level",
                "warning",
            ],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    url = f"http://127.0.0.1:{port}"
    server = LiveServer(url, f"ws://127.0.0.1:{port}", env, process, log)
    try:
        _wait_healthy(url, process, log, 90.0)
    except RuntimeError:
        process.kill()
        raise
    return server


def stop_server(server: LiveServer) -> None:
    server.process.terminate()
    try:
        server.process.wait(30)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(10)


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("server")
    server = start_server(tmp)
    for name, role in (("thera", "therapist"), ("resa", "researcher"), ("admin", "admin")):
        server.add_user(name, role)
    try:
        yield server
    finally:
        stop_server(server)
        shutil.rmtree(tmp, ignore_errors=True)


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
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()
