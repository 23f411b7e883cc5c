"""Figures from the server: steps, walking time, cadence, distance and assistance are the
server's counters in every frame and in the live status, so two screens opened at different
moments (or a reload) show the same numbers, and a late screen's walking time is the
session's, not the time since it opened. The frames mark stance and swing."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from tests.backend.conftest import LiveServer, new_patient, new_session, start_running
from tests.backend.wsclient import collect, frames_of, open_socket, telemetry_url

STRIDE_1_9_KMH_S = 1.70  # the reference's stride time at 1.9 km/h (docs/model.md)


def _frames(url: str, seconds: float, out: list[dict[str, Any]]) -> None:
    with open_socket(url) as ws:
        for message in collect(ws, seconds):
            out.extend(frames_of(message))


def test_two_screens_opened_at_different_times_show_the_same_figures(
    live_server: LiveServer,
) -> None:
    api = live_server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=60.0, speed_kmh=1.9)["id"])
    start_running(api, sid)
    url = telemetry_url(live_server, sid, live_server.token("thera"))
    early: list[dict[str, Any]] = []
    late: list[dict[str, Any]] = []
    try:
        first = threading.Thread(target=_frames, args=(url, 9.0, early))
        first.start()
        time.sleep(6.5)
        _frames(url, 2.0, late)
        live = api.get(f"/api/sessions/{sid}").json()["live"]
        first.join()
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    assert early and late
    assert {f["gait_phase"] for f in early} == {"stance", "swing"}
    # the same counts wherever the same frame was counted last
    by_t = {f["figures"]["t_s"]: f["figures"] for f in early if f["figures"]["t_s"] is not None}
    common = [f["figures"] for f in late if f["figures"]["t_s"] in by_t]
    assert common, "the two screens never showed the counts of the same moment"
    for figures in common:
        assert figures == by_t[figures["t_s"]]
    # the late screen starts with the session's walking time, not with zero
    opened = late[0]["figures"]
    assert opened["walking_time_s"] > 5.0 and opened["steps"] >= 4
    assert abs(opened["walking_time_s"] - opened["t_s"]) < 0.01
    last = late[-1]["figures"]
    assert last["distance_m"] == round(1.9 / 3.6 * last["walking_time_s"], 3)
    cadence = last["cadence_steps_per_min"]
    assert cadence is not None and abs(cadence - 120.0 / STRIDE_1_9_KMH_S) < 0.15 * 70.6, last
    # the live status carries the same counters
    assert live["figures"]["steps"] >= opened["steps"]
    assert live["figures"]["walking_time_s"] >= opened["walking_time_s"]


def test_the_summary_gives_the_figures_the_screens_showed(live_server: LiveServer) -> None:
    """The end-of-session summary (and so the report) reads the server's own counts, stored
    with the frames they counted: they equal a fresh count over every stored frame, and
    they are no fewer than the last a screen showed."""
    import csv
    import io

    import numpy as np

    from controller.runtime.telemetry import PACKED_COLUMNS
    from sessions.live_figures import LiveFigures

    api = live_server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=60.0, speed_kmh=2.6)["id"])
    start_running(api, sid)
    seen: list[dict[str, Any]] = []
    try:
        _frames(telemetry_url(live_server, sid, live_server.token("thera")), 7.0, seen)
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    deadline = time.monotonic() + 30.0
    while api.get(f"/api/sessions/{sid}").json()["state"] in ("running", "stopping"):
        assert time.monotonic() < deadline
        time.sleep(0.2)
    outcome = api.get(f"/api/sessions/{sid}/summary").json()["outcome"]
    shown = seen[-1]["figures"]
    assert outcome["steps"] >= shown["steps"] and outcome["walking_time_s"] >= shown["t_s"]
    rows = list(csv.DictReader(io.StringIO(api.get(f"/api/sessions/{sid}/telemetry.csv").text)))
    count = LiveFigures(0.005, 2.6, np.array([False, True, False]), 150.0)
    for r in rows:
        row = np.full(len(PACKED_COLUMNS), np.nan)
        row[PACKED_COLUMNS.index("t_s")] = float(r["t_s"])
        row[PACKED_COLUMNS.index("phase")] = float(r["phase"])
        row[PACKED_COLUMNS.index("subphase")] = float(r["subphase"])
        count.take(row)
    recount = count.snapshot()
    assert outcome["steps"] == recount["steps"], (outcome, recount)
    assert abs(outcome["walking_time_s"] - recount["walking_time_s"]) < 0.006
    assert outcome["cadence_steps_per_min"] == pytest.approx(
        60.0 * recount["steps"] / recount["walking_time_s"], rel=1e-3
    )
