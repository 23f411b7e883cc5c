"""Two emulated exoskeletons on one server: each runs its own session at once, a device's own
e-stop stops its session and not the other's, the global e-stop stops both, and a second
start on a busy device, or for a patient already walking, gets 409. Devices are added with
the real CLI against the server's store; everything else is HTTP against the real server."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    run_cli,
    start_running,
    start_server,
    stop_server,
)


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """A server whose installation is an emulated device (``default``, made at its first
    start), plus a second emulated device ``exo-2`` on a bus of its own, two simulated ones
    of the same site and a simulated one of another site."""
    env = {
        "EXOTUTOR_PLANT": "can-emulator",
        "EXOTUTOR_CAN_CHANNEL": f"dev1-{uuid.uuid4().hex[:8]}",
        "EXOTUTOR_VELOCITY_LIMIT_RAD_S": "9",
        "EXOTUTOR_VISER_ENABLED": "false",
    }
    server = start_server(Path(tmp_path_factory.mktemp("devices")), env)
    server.add_user("thera", "therapist")
    server.add_user("boss", "admin")
    server.add_user("resa", "researcher")
    run_cli(
        server,
        *("devices", "add", "exo-2", "--site", "default", "--plant", "can-emulator"),
        *("--channel", f"dev2-{uuid.uuid4().hex[:8]}", "--node-id", "knee=1"),
        *("--limit", "velocity_limit_rad_s=8", "--limit", "torque_limit_nm.knee=40"),
    )
    for name in ("sim-1", "sim-2"):
        run_cli(server, "devices", "add", name, "--site", "default", "--plant", "sim")
    run_cli(server, "sites", "add", "ward-b")
    run_cli(server, "devices", "add", "sim-b", "--site", "ward-b", "--plant", "sim")
    try:
        yield server
    finally:
        stop_server(server)


def _devices(api: httpx.Client) -> dict[str, dict[str, Any]]:
    r = api.get("/api/devices")
    assert r.status_code == 200, r.text
    return {d["name"]: d for d in r.json()}


def test_the_cli_lists_the_default_from_the_settings_and_audits_additions(
    two_devices: LiveServer,
) -> None:
    rows = {d["name"]: d for d in json.loads(run_cli(two_devices, "devices", "list", "--json"))}
    assert set(rows) == {"default", "exo-2", "sim-1", "sim-2", "sim-b"}
    default = rows["default"]
    assert default["plant"] == "can-emulator" and default["site"] == "default"
    assert default["limits"]["velocity_limit_rad_s"] == 9.0  # EXOTUTOR_* became its own
    assert rows["exo-2"]["limits"] == {
        "velocity_limit_rad_s": 8.0,
        "torque_limit_nm": {"knee": 40.0},
    }
    assert rows["exo-2"]["node_ids"] == {"knee": 1}
    assert "no drive to check" in run_cli(two_devices, "devices", "check", "sim-b")
    checked = json.loads(run_cli(two_devices, "devices", "check", "exo-2", "--json"))
    assert checked["knee"]["state_reached"].upper() == "OPERATION ENABLED"
    boss = two_devices.client("boss")
    for name in ("exo-2", "sim-b"):
        rows = boss.get("/api/admin/audit", params={"subject": f"device {name}"}).json()
        assert [r["action"] for r in rows] == ["device_add"], rows
        assert rows[0]["actor"].endswith("(cli)")


def test_the_device_is_named_when_the_site_has_several(two_devices: LiveServer) -> None:
    api = two_devices.client("thera")
    patient = new_patient(api)
    body = {"patient_id": patient, "exoskeleton": "knee", "duration_s": 60.0}
    for device, words in ((None, "name one"), ("nope", "no such device"), ("sim-b", "no such")):
        r = api.post("/api/sessions", json={**body, **({"device": device} if device else {})})
        assert r.status_code == 422, r.text
        assert "device" in r.json()["detail"] and words in r.json()["detail"], r.text
    ok = api.post("/api/sessions", json={**body, "device": "exo-2"})
    assert ok.status_code == 201 and ok.json()["device"] == "exo-2", ok.text
    # the device's own limits bound what a session may ask for (exo-2: 40 N m at the knee)
    high = {**body, "device": "exo-2", "scenario": {"exoskeleton": {"torque_limit_nm": 50}}}
    r = two_devices.client("resa").post("/api/sessions", json=high)
    assert r.status_code == 422 and "40" in r.json()["detail"], r.text


def _live(api: httpx.Client, sid: int) -> dict[str, Any]:
    return dict(api.get(f"/api/sessions/{sid}").json()["live"] or {})


def test_a_busy_device_or_a_walking_patient_refuses_a_second_start(
    two_devices: LiveServer,
) -> None:
    api = two_devices.client("thera")
    walker = new_patient(api)
    first = int(new_session(api, walker, device="default", duration_s=120.0)["id"])
    busy = int(new_session(api, new_patient(api), device="default")["id"])
    again = int(new_session(api, walker, device="exo-2")["id"])
    try:
        start_running(api, first)
        r = api.post(f"/api/sessions/{busy}/start")
        assert r.status_code == 409, r.text
        assert "device 'default'" in r.json()["detail"] and f"session {first}" in r.json()["detail"]
        r = api.post(f"/api/sessions/{again}/start")
        assert r.status_code == 409, r.text
        assert f"patient {walker}" in r.json()["detail"]
        assert f"session {first}" in r.json()["detail"]
        devices = _devices(api)
        assert devices["default"]["session"] == first and devices["exo-2"]["session"] is None
    finally:
        for sid in (first, busy, again):
            api.post(f"/api/sessions/{sid}/stop")
    # the device is free again once its session has ended
    assert _devices(api)["default"]["session"] is None


def _wait_safety(api: httpx.Client, sid: int, state: str) -> dict[str, Any]:
    deadline = time.monotonic() + 10.0
    while _live(api, sid).get("safety_state") != state and time.monotonic() < deadline:
        time.sleep(0.05)
    live = _live(api, sid)
    assert live["safety_state"] == state, live
    return live


@pytest.mark.parametrize("pair", [("default", "exo-2"), ("sim-1", "sim-2")])
def test_two_devices_run_at_once_and_each_e_stop_is_its_own(
    two_devices: LiveServer, pair: tuple[str, str]
) -> None:
    """Two emulated exoskeletons (each its own loop process, emulated drives and bus), and two
    simulated ones. (Emulated loops once stopped each other on two cores: a loop's start,
    under SCHED_FIFO, held a CPU for 100+ ms, and the running device's drive emulator, below
    every loop, had none left to answer its own loop; a loop now starts at the normal
    priority and takes SCHED_FIFO just before its first tick.)"""
    api = two_devices.client("thera")
    devices = _devices(api)
    assert {"sim-1", "sim-2"} <= set(devices) and "sim-b" not in devices, "its own site only"
    first, second = pair
    one = int(new_session(api, new_patient(api), device=first, duration_s=120.0)["id"])
    two = int(new_session(api, new_patient(api), device=second, duration_s=120.0)["id"])
    try:
        start_running(api, one)
        start_running(api, two)
        listed = _devices(api)
        assert listed[first]["session"] == one and listed[second]["session"] == two

        # sim-2's own e-stop: its loop acknowledges, the other walks on with torque
        pressed = api.post(f"/api/devices/{devices[second]['id']}/estop")
        assert pressed.status_code == 200, pressed.text
        out = pressed.json()
        assert out["sessions"] == [two] and out["latched"] is False, out
        assert str(two) in out["acknowledged"] or out["ticks"][str(two)] == "starting", out
        _wait_safety(api, two, "estop")
        assert api.get("/api/estop").json()["latched"] is False
        tick = _live(api, one)["tick"]
        time.sleep(0.5)
        still = _live(api, one)
        assert still["safety_state"] in ("ok", "warning"), still.get("stop")
        assert still["run_state"] == "running" and still["tick"] > tick
        assert still["assistance_scale"] > 0.0
        acks = api.get("/api/estop").json()["acknowledged"]
        assert acks[str(two)]["estop"] and not acks[str(one)]["estop"], acks
        health = api.get(f"/api/devices/{devices[second]['id']}/health").json()
        assert health["ok"] is False and health["session"] == two, health
        assert health["safety_state"] == "estop"
        fine = api.get(f"/api/devices/{devices[first]['id']}/health").json()
        assert fine["ok"] is True and fine["session"] == one, fine

        # the global e-stop still stops every device
        everything = api.post("/api/estop")
        assert everything.status_code == 200, everything.text
        assert {one, two} <= set(everything.json()["sessions"])
        _wait_safety(api, one, "estop")
    finally:
        api.post("/api/estop/reset")
        for sid in (one, two):
            api.post(f"/api/sessions/{sid}/stop")
    # one audit row for the device's press, naming only its session
    boss = two_devices.client("boss")
    rows = boss.get("/api/admin/audit", params={"subject": f"device {second}", "action": "estop"})
    assert [r["details"]["sessions"] for r in rows.json()] == [[two]], rows.text
