"""A server killed mid-session: its loop stops by itself, and the restarted server says so,
with every frame the loop ran (from the loop's spool)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from controller.runtime.spool import SpoolReader, spool_path
from sessions.db import open_database
from sessions.telemetry import read_telemetry
from tests.backend.conftest import (
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)

ENV = {"EXOTUTOR_VISER_ENABLED": "false"}
SOAK_ENV = "EXOTUTOR_CRASH_SOAK"
"""How many sessions the random-SIGKILL test kills its server in (``make crash-soak``: 20)."""
RATE_HZ = 200.0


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


def _kill_server(server: object) -> None:
    """SIGKILL the server process itself (not its group), then wait until its loops are gone."""
    process = server.process  # type: ignore[attr-defined]
    loops = [p for p in _children(process.pid) if p != process.pid]
    process.send_signal(signal.SIGKILL)
    process.wait(10)
    deadline = time.monotonic() + 10.0
    while any(_alive(p) for p in loops) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in loops), "a loop outlived its server"


def test_random_sigkills_of_the_server_lose_no_frame(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """N sessions, run up to three at a time, started at random moments; the server is
    SIGKILLed at a random moment of each round; after each restart the stored frames are the
    ticks each loop ran, to the frame (the loop's last tick is in its spool's header)."""
    sessions = int(os.environ.get(SOAK_ENV, "3"))
    rng = random.Random(27)
    tmp = Path(tmp_path_factory.mktemp("crash-soak"))
    spools = tmp / "data" / "spool"
    server = start_server(tmp, ENV)
    ran: dict[int, int] = {}
    try:
        server.add_user("soak-thera", "therapist")
        while len(ran) < sessions:
            api = server.client("soak-thera")
            round_ids = []
            for _ in range(min(3, sessions - len(ran))):
                sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
                start_running(api, sid)
                round_ids.append(sid)
                time.sleep(rng.uniform(0.0, 1.0))
            time.sleep(rng.uniform(0.1, 2.0))
            _kill_server(server)
            for sid in round_ids:
                with SpoolReader(spool_path(spools, sid)) as spool:
                    header = spool.header()
                assert header.closed and header.lost == 0 and header.first_tick == 0
                assert header.rows == header.last_tick + 1
                ran[sid] = header.last_tick + 1
            server = start_server(tmp, ENV)  # imports the spools' tails before anything else
            api = server.client("soak-thera")
            for sid in round_ids:
                session = api.get(f"/api/sessions/{sid}").json()
                assert session["state"] == "interrupted", session
                assert f"ticks 0-{ran[sid] - 1}" in session["end_reason"], session
                assert session["recorded_frames"] == ran[sid], (session, ran[sid])
                assert session["dropped_frames"] == 0
                assert not spool_path(spools, sid).exists()
    finally:
        if server.process.poll() is None:
            stop_server(server)
    database = open_database(
        f"sqlite:///{tmp / 'data' / 'exotutor.sqlite3'}", migrate=False, recover=False
    )
    try:
        with database.session() as db:
            stored = {sid: read_telemetry(db, sid) for sid in ran}
    finally:
        database.close()
    for sid, ticks in ran.items():
        t = stored[sid].column("t_s").astype(np.float64)
        print(f"session {sid}: {ticks} ticks run, {len(t)} frames stored")
        assert len(t) == ticks
        np.testing.assert_array_equal(np.rint(t * RATE_HZ), np.arange(ticks))  # each tick once
