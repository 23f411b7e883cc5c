"""A server killed mid-session: its loop stops by itself, and the restarted server says so."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.backend.conftest import (
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)

ENV = {"EXOTUTOR_VISER_ENABLED": "false"}


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its dead parent's reaper) counts as gone
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_sigkill_of_the_server_stops_the_loop_and_marks_the_session(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    tmp = Path(tmp_path_factory.mktemp("crash"))
    server = start_server(tmp, ENV)
    try:
        server.add_user("crash-thera", "therapist")
        api = server.client("crash-thera")
        sid = new_session(api, new_patient(api), duration_s=600.0)["id"]
        start_running(api, sid)
        time.sleep(1.0)
        loops = [p for p in _children(server.process.pid) if p != server.process.pid]
        assert loops, "no loop process found under the server"
        server.process.send_signal(signal.SIGKILL)
        server.process.wait(10)
        deadline = time.monotonic() + 10.0
        while any(_alive(p) for p in loops) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in loops), "the loop outlived its server"
    finally:
        if server.process.poll() is None:
            stop_server(server)
    restarted = start_server(tmp, ENV)
    try:
        session = restarted.client("crash-thera").get(f"/api/sessions/{sid}").json()
    finally:
        stop_server(restarted)
    assert session["state"] == "interrupted", session
    assert "ended without closing it" in session["end_reason"]
    assert session["recorded_frames"] > 0  # what was committed before the kill is kept
