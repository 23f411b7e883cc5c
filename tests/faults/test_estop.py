"""The e-stop reaches every loop whatever the server, the database or a start is doing, and
its latch survives a restart; resets clear only what they name."""

from __future__ import annotations

import os
import random
import sqlite3
import threading
import time
from pathlib import Path

import httpx
import pytest

from backend.devserver import start_server, stop_server
from sessions.db import SQLITE_FILENAME
from tests.faults.conftest import (
    LiveServer,
    add_users,
    new_patient,
    new_session,
    reset_estop,
    start_running,
    torque_rows,
    wait_state,
)

RACES = int(os.environ.get("EXOTUTOR_FAULT_RACES", "3"))
"""Start/e-stop races in the suite (``make faults`` runs 50)."""


def _zero_from(rows: list[tuple[int, float]], tick: int) -> None:
    after = [(t, tau) for t, tau in rows if t >= tick]
    assert after, "no frame recorded after the e-stop"
    assert max(tau for _, tau in after) == 0.0, after[:5]


def test_estop_while_the_database_is_locked(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=120.0)["id"])
    start_running(api, sid)
    time.sleep(1.0)
    db_file = Path(faults_server.env["EXOTUTOR_DATA_DIR"]) / SQLITE_FILENAME
    assert db_file.exists()
    locked = threading.Event()
    release = threading.Event()

    def hold_the_write_lock() -> None:  # another process's writer, as a stuck job would
        conn = sqlite3.connect(db_file, timeout=30, isolation_level=None)
        conn.execute("BEGIN IMMEDIATE")
        locked.set()
        release.wait(8.0)
        conn.execute("ROLLBACK")
        conn.close()

    holder = threading.Thread(target=hold_the_write_lock)
    holder.start()
    try:
        assert locked.wait(10)
        started = time.perf_counter()
        r = api.post("/api/estop")
        elapsed = time.perf_counter() - started
        assert r.status_code == 200, r.text
        # gross stall bound: the lock is held for 8 s, so a press that waited on the store
        # would take 8 s; the press's own speed is benchmarks/bench_estop.py's business
        assert elapsed < 4.0, f"e-stop took {elapsed:.3f} s with the database locked"
        tick = r.json()["ticks"][str(sid)]
        assert isinstance(tick, int)
        assert api.get("/api/health").json()["estop_latched"] is True
    finally:
        release.set()
        holder.join()
    api.post(f"/api/sessions/{sid}/stop")
    _zero_from(torque_rows(api, sid), tick)
    reset_estop(api)


@pytest.mark.parametrize("race", range(RACES))
def test_an_estop_pressed_while_a_session_starts_reaches_it(
    faults_server: LiveServer, race: int
) -> None:
    api = faults_server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=60.0)["id"])
    rng = random.Random(race)
    r = api.post(f"/api/sessions/{sid}/start")
    assert r.status_code == 200 and r.json()["state"] == "starting", r.text
    time.sleep(rng.uniform(0.0, 3.0))  # anywhere in the warm-up, or just after it
    stop = api.post("/api/estop")
    assert stop.status_code == 200, stop.text
    ack = stop.json()["ticks"].get(str(sid))
    assert ack is not None
    # the e-stop pauses a running loop (re-arm): it is paused, or aborted if it never ran
    body = wait_state(api, sid, {"paused", "aborted"})
    if body["state"] == "paused":
        time.sleep(0.5)  # frames after the e-stop
    api.post(f"/api/sessions/{sid}/stop")
    rows = torque_rows(api, sid)
    _zero_from(rows, 0 if ack == "starting" else int(ack))
    reset_estop(api)


def test_reset_clears_only_what_it_names(faults_server: LiveServer) -> None:
    api = faults_server.client("thera")
    research = faults_server.client("resa")
    # a patient's own knee range of 0-20 deg (after surgery, say): the mechanical margin past
    # it is 40 deg, which the first swing passes: a rom_stop of that session alone; the
    # healthy patient's session has no trip of its own
    narrow = {"safety": {"rom_deg": {"knee": [0.0, 20.0]}}}
    tripped = int(new_session(research, new_patient(api), preset="healthy", scenario=narrow)["id"])
    healthy = int(new_session(api, new_patient(api), preset="healthy")["id"])
    assert api.post(f"/api/sessions/{tripped}/start").status_code == 200
    start_running(api, healthy)
    deadline = time.monotonic() + 30
    while (api.get(f"/api/sessions/{tripped}").json()["live"] or {}).get(
        "safety_state"
    ) != "stopped":
        assert time.monotonic() < deadline, "the narrow-range session never tripped"
        time.sleep(0.1)
    body = wait_state(api, tripped, {"paused"})  # a stop pauses it: re-armed, never restarted
    assert body["live"]["stop"]["kind"] == "rom_stop" and body["live"]["stop"]["joint"] == "knee"
    assert body["live"]["assistance_scale"] == 0.0
    assert api.post("/api/estop").status_code == 200
    time.sleep(0.2)
    for sid in (tripped, healthy):
        assert api.get(f"/api/sessions/{sid}").json()["live"]["safety_state"] == "estop"
    reset_estop(api)
    time.sleep(0.3)
    assert api.get(f"/api/sessions/{healthy}").json()["live"]["safety_state"] in ("ok", "warning")
    assert api.get(f"/api/sessions/{tripped}").json()["live"]["safety_state"] == "stopped"
    # a per-session reset needs a reason and acts on that session only
    r = api.post(f"/api/sessions/{healthy}/safety/reset", json={})
    assert r.status_code == 422 and "reason" in r.text
    r = api.post(f"/api/sessions/{healthy}/safety/reset", json={"reason": "checked the patient"})
    assert r.status_code == 200, r.text
    assert api.get(f"/api/sessions/{tripped}").json()["live"]["safety_state"] == "stopped"
    # the healthy session is re-armed, paused; Resume brings assistance back
    assert wait_state(api, healthy, {"paused"})["live"]["assistance_scale"] == 0.0
    resumed = api.post(f"/api/sessions/{healthy}/resume")
    assert resumed.status_code == 200 and resumed.json()["state"] == "running", resumed.text
    refused = api.post(f"/api/sessions/{tripped}/resume")  # its own stop holds
    assert refused.status_code == 409 and "reset this session" in refused.json()["detail"]
    # the per-session reset never clears a latched e-stop
    assert api.post("/api/estop").status_code == 200
    r = api.post(f"/api/sessions/{healthy}/safety/reset", json={"reason": "try to bypass"})
    assert r.status_code == 200 and "e-stop stays latched" in r.json()["message"]
    time.sleep(0.1)
    assert api.get(f"/api/sessions/{healthy}").json()["live"]["safety_state"] == "estop"
    reset_estop(api)
    for sid in (tripped, healthy):
        api.post(f"/api/sessions/{sid}/stop")


def test_the_latch_survives_a_restart(tmp_path: Path) -> None:
    server = add_users(start_server(tmp_path))
    try:
        api = server.client("thera")
        sid = int(new_session(api, new_patient(api))["id"])
        assert api.post("/api/estop").status_code == 200
        assert api.post(f"/api/sessions/{sid}/start").status_code == 409
    finally:
        stop_server(server)
    server = start_server(tmp_path)
    try:
        anonymous = httpx.Client(base_url=server.base_url, timeout=30)
        assert anonymous.get("/api/health").json()["estop_latched"] is True
        api = server.client("thera")
        r = api.post(f"/api/sessions/{sid}/start")
        assert r.status_code == 409 and "e-stop" in r.text
        assert api.get("/api/estop").json()["by"] == "thera"
        reset_estop(api)
        assert anonymous.get("/api/health").json()["estop_latched"] is False
        start_running(api, sid)
        api.post(f"/api/sessions/{sid}/stop")
    finally:
        stop_server(server)
