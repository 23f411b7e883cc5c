"""The researchers' endpoints against a running server: MCAP telemetry and what-if replay.

Sessions are recorded the way a researcher records one without the robot: ``exotutor
sessions simulate`` on the server's own database.
"""

from __future__ import annotations

import io
import json
import re
import subprocess
import time

import httpx
from mcap.reader import make_reader

from backend.devserver import EXOTUTOR, LiveServer

from .conftest import new_patient, unique_code


def record_session(server: LiveServer, api: httpx.Client, *args: str) -> int:
    """A completed simulated session of a new patient, stored by the real CLI."""
    code = unique_code("R")
    new_patient(api, code=code)
    done = subprocess.run(
        [EXOTUTOR, "sessions", "simulate", "--patient", code, *args],
        env=server.env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    found = re.search(r"session (\d+) recorded: (\d+) steps, (\d+) frames", done.stdout)
    assert found, done.stdout
    return int(found.group(1))


def test_telemetry_mcap_streams_the_recorded_frames(live_server: LiveServer) -> None:
    with live_server.client("thera") as api:
        sid = record_session(live_server, api, "--steps", "3", "--seed", "4")
        frames = api.get(f"/api/sessions/{sid}").json()["recorded_frames"]
        r = api.get(f"/api/sessions/{sid}/telemetry.mcap")
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/octet-stream"
        assert f'filename="session-{sid}.mcap"' in r.headers["content-disposition"]
        summary = make_reader(io.BytesIO(r.content)).get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[c]: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts["/exotutor/angles"] == counts["/exotutor/gait"] == frames > 0
        assert api.get("/api/sessions/999999/telemetry.mcap").status_code == 404
    with live_server.client() as anonymous:
        assert anonymous.get(f"/api/sessions/{sid}/telemetry.mcap").status_code == 401


def _poll(api: httpx.Client, url: str, timeout_s: float = 240.0) -> dict[str, object]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = api.get(url)
        assert r.status_code == 200, r.text
        body = r.json()
        if body["state"] in ("done", "failed"):
            return body
        assert body["state"] in ("queued", "running")
        time.sleep(0.5)
    raise AssertionError(f"{url} did not finish in {timeout_s} s")


def test_replay_is_a_job_a_researcher_starts_and_polls(live_server: LiveServer) -> None:
    with live_server.client("thera") as therapist:
        sid = record_session(live_server, therapist, "--steps", "4", "--seed", "2")
        r = therapist.post(f"/api/sessions/{sid}/replay", json={"alpha": 1e4, "beta": 1.0})
        assert r.status_code == 403, r.text
    with live_server.client("resa") as api:
        r = api.post(
            f"/api/sessions/{sid}/replay",
            json={"alpha": 2e4, "beta": 0.5, "controller": "mpc"},
        )
        assert r.status_code == 202, r.text
        job = r.json()
        assert job["state"] in ("queued", "running", "done") and job["session_id"] == sid
        assert r.headers["location"] == f"/api/replays/{job['id']}"
        body = _poll(api, f"/api/replays/{job['id']}")
        assert body["state"] == "done", body
        result = body["result"]
        assert isinstance(result, dict)
        assert result["controller"] == "mpc" and result["alpha"] == 2e4
        assert set(result["predicted"]["metrics"]) == {
            "e_rms_deg",
            "tau_user_rms_nm",
            "tau_robot_rms_nm",
        }
        assert result["recorded"]["metrics"]["e_rms_deg"] > 0
        json.dumps(result)  # plain JSON all through
        # bad input: 422 naming the field and the range; unknown ids: 404
        bad = api.post(f"/api/sessions/{sid}/replay", json={"alpha": -1.0, "beta": 1.0})
        assert bad.status_code == 422 and "alpha" in bad.text and "allowed range" in bad.text
        bad = api.post(
            f"/api/sessions/{sid}/replay", json={"alpha": 1.0, "beta": 1.0, "controller": "x"}
        )
        assert bad.status_code == 422 and "controller" in bad.text
        assert api.post(
            "/api/sessions/999999/replay", json={"alpha": 1, "beta": 1}
        ).status_code == (404)
        assert api.get("/api/replays/999999").status_code == 404
