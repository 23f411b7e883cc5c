"""``GET /api/sessions/{id}/suggestion`` (issue 17) against a running server.

Sessions are recorded with ``exotutor sessions simulate`` on the server's own database (a
simulated session stores the patient impedance it drew with each step).
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import httpx

from backend.devserver import EXOTUTOR, LiveServer

from .conftest import new_patient, new_session, start_running, unique_code


def recorded(server: LiveServer, api: httpx.Client, preset: str, tmp: Path) -> int:
    code = unique_code("S")
    new_patient(api, code=code)
    scenario = tmp / f"{preset}.toml"
    scenario.write_text(f'preset = "{preset}"\n[controller]\nkind = "mpc"\n')
    done = subprocess.run(
        [EXOTUTOR, "sessions", "simulate", str(scenario), "--patient", code, "--steps", "6"],
        env=server.env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    found = re.search(r"session (\d+) recorded", done.stdout)
    assert found, done.stdout
    return int(found.group(1))


def test_suggestion_of_a_recorded_session(live_server: LiveServer, tmp_path: Path) -> None:
    with live_server.client("thera") as api:
        knee = {}
        for preset in ("mild", "severe"):
            sid = recorded(live_server, api, preset, tmp_path)
            r = api.get(f"/api/sessions/{sid}/suggestion")
            assert r.status_code == 200, r.text
            out = r.json()
            assert {"joints", "alpha", "beta", "estimated", "in_force", "apply"} <= set(out)
            assert set(out["joints"]) == {"knee"}
            assert set(out["joints"]["knee"]) == {
                "stiffness_nm_per_rad",
                "damping_nms_per_rad",
                "reason",
            }
            assert out["in_force"]["controller"] == "mpc"
            assert out["apply"]["stiffness_nm_per_rad"][0] == 0.0  # the hip is not actuated
            knee[preset] = out["joints"]["knee"]["stiffness_nm_per_rad"]
            assert out["apply"]["stiffness_nm_per_rad"][1] == knee[preset]
        assert knee["severe"] > knee["mild"]
        assert "below the range of mild impairment" in out["joints"]["knee"]["reason"]  # severe


def test_the_suggestion_of_a_running_session_is_a_change_the_loop_accepts(
    live_server: LiveServer,
) -> None:
    """Live, the suggested stiffness can lie more than one live step above the loop's: the
    body the suggestion gives to apply is then the first step (with a note saying so), and
    the live change it makes is accepted."""
    with live_server.client("resa") as api:
        sid = int(new_session(api, new_patient(api), preset="severe")["id"])
        start_running(api, sid)
        try:
            deadline = time.monotonic() + 60.0
            while (r := api.get(f"/api/sessions/{sid}/suggestion")).status_code == 409:
                assert time.monotonic() < deadline, r.text
                time.sleep(0.5)
            out = r.json()
            wanted = out["joints"]["knee"]["stiffness_nm_per_rad"]
            applied = out["apply"]["stiffness_nm_per_rad"][1]
            if out["apply_note"] is None:
                assert applied == wanted
            else:
                assert applied < wanted and "apply again" in out["apply_note"]
            changed = api.patch(f"/api/sessions/{sid}/controller", json=out["apply"])
            assert changed.status_code == 200, changed.text
            assert changed.json()["params"]["stiffness_nm_per_rad"][1] == applied
        finally:
            api.post(f"/api/sessions/{sid}/stop")


def test_suggestion_needs_an_estimated_step(live_server: LiveServer) -> None:
    with live_server.client("thera") as api:
        sid = new_session(api, new_patient(api))["id"]  # created, never run
        r = api.get(f"/api/sessions/{sid}/suggestion")
        assert r.status_code == 409 and "no per-step estimate" in r.text
        assert api.get("/api/sessions/999999/suggestion").status_code == 404
    with live_server.client() as anonymous:
        assert anonymous.get(f"/api/sessions/{sid}/suggestion").status_code == 401


def test_api_scenario_takes_a_patient_schedule(live_server: LiveServer) -> None:
    """The schedule reaches a session through the API's ``scenario`` (researchers)."""
    schedule = [{"from_step": 0, "preset": "severe"}, {"from_step": 18, "preset": "mild"}]
    with live_server.client("resa") as api:
        patient = new_patient(api)
        r = api.post(
            "/api/sessions",
            json={
                "patient_id": patient,
                "controller": {"kind": "mpc"},
                "scenario": {"patient": {"schedule": schedule}},
            },
        )
        assert r.status_code == 201, r.text
        bad = api.post(
            "/api/sessions",
            json={
                "patient_id": patient,
                "scenario": {"patient": {"schedule": [{"from_step": 0, "preset": "weak"}]}},
            },
        )
        assert bad.status_code == 422 and "patient.schedule[0].preset" in bad.text
