"""A session through the server on the CAN path: CANopen drive emulator on python-can's
virtual bus, the real CiA 402 stack in the loop process, frames streamed as on the simulator."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from controller.hardware.busload import heartbeat_load, tick_traffic
from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url


@pytest.fixture(scope="module")
def can_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    env = {
        "EXOTUTOR_PLANT": "can-emulator",
        "EXOTUTOR_CAN_CHANNEL": f"srv-{uuid.uuid4().hex[:8]}",
        "EXOTUTOR_VISER_ENABLED": "false",
    }
    server = start_server(Path(tmp_path_factory.mktemp("can")), env)
    server.add_user("thera", "therapist")
    try:
        yield server
    finally:
        stop_server(server)


def test_a_session_runs_over_canopen(can_server: LiveServer) -> None:
    api = can_server.client("thera")
    assert api.get("/api/health").json()["plant"] == "can-emulator"
    session = new_session(api, new_patient(api), duration_s=60.0)
    assert session["plant"] == "can"
    sid = session["id"]
    start_running(api, sid)
    try:
        with open_socket(telemetry_url(can_server, sid, can_server.token("thera"))) as ws:
            frames = [f for m in collect(ws, 3.0) for f in frames_of(m)]
        live = api.get(f"/api/sessions/{sid}").json()["live"]
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    assert live["safety_state"] in ("ok", "warning"), live
    assert len(frames) >= 60
    knee = [f["joints"]["knee"] for f in frames]
    reported = [k["tau_robot_nm"] for k in knee if k["tau_robot_nm"] is not None]
    # On a loaded machine a TxPDO may miss its tick: the supervisor tolerates a few in a row.
    assert len(reported) >= 0.5 * len(knee), "the drive reports its torque"  # timing: bench loop
    assert max(abs(t) for t in reported) > 0.1
    time.sleep(0.5)
    summary = api.get(f"/api/sessions/{sid}/report.json").json()
    assert summary["session"]["recorded_frames"] > 0 and summary["session"]["plant"] == "can"
    assert summary["metrics"]["knee"], "per-step metrics stored from the live frames"


def test_the_device_health_has_the_drive_from_the_loop(can_server: LiveServer) -> None:
    """The loop process publishes its drives' power state, the age of their last heartbeat and
    the bus load of its traffic; the device's health shows them while the session runs."""
    api = can_server.client("thera")
    (device,) = [d for d in api.get("/api/devices").json() if d["name"] == "default"]
    idle = api.get(f"/api/devices/{device['id']}/health").json()
    assert idle["drive_state"] is None and idle["bus_load_pct"] is None
    sid = new_session(api, new_patient(api), duration_s=60.0)["id"]
    start_running(api, sid)
    try:
        deadline = time.monotonic() + 10.0
        health = api.get(f"/api/devices/{device['id']}/health").json()
        while health["bus_load_pct"] is None and time.monotonic() < deadline:
            time.sleep(0.1)
            health = api.get(f"/api/devices/{device['id']}/health").json()
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    assert health["session"] == sid
    assert health["drive_state"] == "OPERATION ENABLED", health
    # the emulated knee drive beats every 50 ms; a loaded test machine may add some
    assert health["heartbeat_age_ms"] is not None and 0.0 <= health["heartbeat_age_ms"] < 500.0
    # one drive at up to 200 ticks/s on 500 kbit/s: SYNC, RxPDO and two TxPDOs per tick
    expected = 100.0 * (tick_traffic(1).load(500_000, 200.0) + heartbeat_load(500_000, 1, 50, 50))
    assert 0.3 * expected < health["bus_load_pct"] <= 1.05 * expected, (health, expected)
