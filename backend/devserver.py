"""A real exotutor server in a subprocess, for the tests and the benchmarks.

``exotutor serve`` on a free loopback port, with its own data directory (SQLite), users
added with the real CLI, and logged-in HTTP clients. Nothing here is a stand-in: it is the
server a clinic would run, started the way a person starts it.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

EXOTUTOR = str(Path(sys.executable).with_name("exotutor"))
PASSWORD = "correct horse battery"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LiveServer:
    """A running server: its URLs, environment, process and log."""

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
        if done.returncode != 0:
            raise RuntimeError(f"users add {name}: {done.stderr}")

    def token(self, name: str, password: str = PASSWORD) -> str:
        if name not in self.tokens:
            r = httpx.post(
                f"{self.base_url}/api/auth/token",
                data={"username": name, "password": password},
                timeout=30,
            )
            r.raise_for_status()
            self.tokens[name] = r.json()["access_token"]
        return self.tokens[name]

    def client(self, name: str | None = None) -> httpx.Client:
        """An HTTP client, logged in as ``name`` (None: anonymous)."""
        headers = {} if name is None else {"Authorization": f"Bearer {self.token(name)}"}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=60)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def signing_key(self) -> str:
        """The key the server generated into its data directory (tests forge tokens with it)."""
        return (Path(self.env["EXOTUTOR_DATA_DIR"]) / "secret.key").read_text().strip()


def _wait_healthy(server: LiveServer, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.process.poll() is not None:
            raise RuntimeError(
                f"the server exited with {server.process.returncode}:\n{server.log()}"
            )
        with contextlib.suppress(httpx.HTTPError):  # not listening yet: try again
            if httpx.get(f"{server.base_url}/api/health", timeout=2).status_code == 200:
                return
        time.sleep(0.2)
    raise RuntimeError(f"the server did not come up in {timeout_s} s:\n{server.log()}")


def start_server(
    tmp: Path, extra_env: dict[str, str] | None = None, log_level: str = "warning"
) -> LiveServer:
    """Start ``exotutor serve`` with its data in ``tmp`` and wait until it answers.

    The server gets SQLite in ``tmp`` unless ``extra_env`` names ``EXOTUTOR_DATABASE_URL``
    (the caller's own is never inherited).
    """
    port = free_port()
    inherited = {k: v for k, v in os.environ.items() if k != "EXOTUTOR_DATABASE_URL"}
    env = {
        **inherited,
        "EXOTUTOR_DATA_DIR": str(tmp / "data"),
        "EXOTUTOR_PORT": str(port),
        "EXOTUTOR_VISER_PORT": "0",
        "EXOTUTOR_LINK_LOSS_POLICY": "hold",
        # the loop warms itself up; a background warm-up beside a test's first session would
        # take the CPUs a 2-core machine needs for that session's deadlines
        "EXOTUTOR_WARM_UP_AT_START": "false",
        **(extra_env or {}),
    }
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
                log_level,
            ],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    server = LiveServer(f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}", env, process, log)
    try:
        _wait_healthy(server, 90.0)
    except RuntimeError:
        process.kill()
        raise
    return server


def stop_server(server: LiveServer) -> None:
    """SIGTERM (uvicorn shuts down: loops stop, sessions closed), then kill if need be."""
    server.process.terminate()
    try:
        server.process.wait(30)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(10)
