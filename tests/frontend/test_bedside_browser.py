"""What the therapist sees is what the robot does (issue 16), in Chromium against the server.

* two new patients: the second is the one selected, and its session is stored against it;
* e-stop → reset (confirmed) → the session is paused at zero torque → Resume ramps the help
  in from zero (torque in the first 100 ms below 2 N·m);
* a safety stop: a banner with the joint, the value and the limit, the state and the
  assistance figure saying so, and the per-session reset with a reason;
* a reload mid-session takes the same session up again without the link-loss policy, with
  the session's steps and walking time (the server's counters, not the screen's since its
  reload), as the second screen shows them; a second screen observes until it takes
  control, and the first is told;
* healthy walking with the leg view on and ten more sockets: no warning, no notice, the
  page's socket at >= 45 frames/s, no frame lost (30 s in the suite, the issue's 60 s with
  ``make bedside``; tests/runtime/test_alarms.py walks 60 s under every controller).

Frame rates, first-frame times and drops are printed: the figures are the benchmarks' (the
bounds asserted are the issue's, with the page's own meters).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import statistics
import threading
import time
from typing import Any

import pytest

from tests.backend.wsclient import frames_of, open_socket, telemetry_url
from tests.frontend.pages import (
    TIMEOUT_MS,
    api_get,
    create_patient,
    create_session,
    expect,
    log_in,
    tid,
)


@pytest.fixture(autouse=True)
def _no_session_left(live_server: Any) -> Any:
    """Whatever a test leaves running is stopped (the next tests, the admin view's "no
    session is running", and the server's four-session limit depend on it)."""
    yield
    api = live_server.client("admin")
    for s in api.get("/api/sessions?state=live").json():
        api.post(f"/api/sessions/{s['id']}/stop")
    api.post("/api/estop/reset")


WALK_S = float(os.environ.get("EXOTUTOR_BROWSER_WALK_S", "30"))


def _wait_text(page: Any, name: str, pattern: str, timeout_ms: int = TIMEOUT_MS) -> None:
    expect(page.locator(tid(name))).to_have_text(re.compile(pattern), timeout=timeout_ms)


def _start(page: Any) -> float:
    """Click Start; seconds until the page's socket counts frames."""
    clicked = time.perf_counter()
    page.click(tid("session-start"))
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=\"fps\"]').textContent) > 0"
    )
    return time.perf_counter() - clicked


def _session_of(live_server: Any, page: Any, code: str, user: str, **body: Any) -> tuple[int, int]:
    """(patient id, session id): an MPC session on the knee for the patient ``code``, created
    over REST by ``user`` with ``body``'s fields (what the page's form does not offer)."""
    patients = {p["code"]: p["id"] for p in api_get(page, "/patients")["body"]}
    fields = {"preset": "moderate", "exoskeleton": "knee", "controller": {"kind": "mpc"}}
    r = live_server.client(user).post(
        "/api/sessions", json={"patient_id": patients[code], **fields, **body}
    )
    assert r.status_code == 201, r.text
    return patients[code], int(r.json()["id"])


def _telemetry(live_server: Any, session_id: int) -> list[dict[str, str]]:
    api = live_server.client("thera")
    r = api.get(f"/api/sessions/{session_id}/telemetry.csv")
    assert r.status_code == 200, r.text
    return list(csv.DictReader(io.StringIO(r.text)))


def _events(live_server: Any, session_id: int) -> list[dict[str, Any]]:
    report = live_server.client("thera").get(f"/api/sessions/{session_id}/report.json")
    return list(json.loads(report.text)["safety_events"])


def test_the_new_patient_is_the_selected_one(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BED-A")
    create_patient(page, "BED-B")  # the picker showed BED-A just before
    expect(page.locator(tid("session-form-title"))).to_have_text("New session for BED-B")
    session_id = create_session(page, "fixed")
    stored = api_get(page, f"/sessions/{session_id}")["body"]
    patients = {p["code"]: p["id"] for p in api_get(page, "/patients")["body"]}
    assert stored["patient_id"] == patients["BED-B"] != patients["BED-A"]


def test_controller_kind_switch_resets_the_weights(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    defaults = api_get(page, "/presets")["body"]["controller_defaults"]
    for kind in ("mpc", "optimal", "mpc"):
        page.select_option(tid("session-controller"), kind)
        alpha = float(page.locator(tid("session-alpha")).input_value())
        assert alpha == pytest.approx(defaults[kind]["alpha"]), kind


def test_estop_reset_rearms_paused_and_resume_ramps_in(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BED-E")
    session_id = create_session(page, "mpc", duration_s=60.0)
    first_frame_s = _start(page)
    _wait_text(page, "session-state", "^running$")
    page.wait_for_timeout(2500)  # a few steps of help
    page.click(tid("estop"))
    _wait_text(page, "session-state", "E-STOP")
    _wait_text(page, "assistance", "^0$")
    expect(page.locator(tid("session-pause"))).to_be_disabled()
    expect(page.locator(tid("session-resume"))).to_be_disabled()
    expect(page.locator(tid("safety-banner"))).to_be_visible()
    # the reset sits apart from the E-STOP button and asks first
    page.click(tid("estop-reset"))
    expect(page.locator(tid("estop-reset-ask"))).to_be_visible()
    assert api_get(page, "/estop")["body"]["latched"] is True
    page.click(tid("estop-reset-confirm"))
    _wait_text(page, "session-state", "^paused")
    expect(page.locator(tid("message"))).to_contain_text("press Resume")
    page.wait_for_timeout(1000)
    _wait_text(page, "assistance", "^0$")  # re-armed: still no help
    expect(page.locator(tid("session-resume"))).to_be_enabled()
    page.click(tid("session-resume"))
    _wait_text(page, "session-state", "^running$")
    page.wait_for_timeout(3500)
    page.click(tid("session-stop"))
    _wait_text(page, "session-state", "^(completed|aborted)$")

    events = _events(live_server, session_id)
    resumed = [e["t_s"] for e in events if e["kind"] == "resumed"]
    estop = [e["t_s"] for e in events if e["kind"] == "estop"]
    assert len(resumed) == 1 and estop and estop[0] < resumed[0]
    rows = _telemetry(live_server, session_id)
    tau = [
        (
            float(r["t_s"]),
            max(abs(float(r[f"tau_command_nm[{j}]"])) for j in ("hip", "knee", "ankle")),
        )
        for r in rows
    ]
    # the "resumed" event is stamped when the server logs it, a few ticks after the loop
    # took the command: the ramp starts within the 0.2 s before it
    t_resume = resumed[0]
    held = [v for t, v in tau if estop[0] + 0.01 <= t < t_resume - 0.2]
    started = next(t for t, v in tau if t > estop[0] and v > 0.0)
    assert started >= t_resume - 0.2
    first_100ms = [v for t, v in tau if started <= t < started + 0.1]
    later = [v for t, v in tau if t >= t_resume + 2.0]
    assert held and max(held) == 0.0  # e-stop and re-armed pause: zero torque
    assert first_100ms and max(first_100ms) < 2.0, max(first_100ms)
    assert later and max(later) > 2.0  # the help came back
    print(
        f"\nstart to first frame on the page {first_frame_s:.2f} s; after Resume "
        f"max torque in 100 ms {max(first_100ms):.2f} N m, later {max(later):.1f} N m"
    )


def test_a_safety_stop_shows_a_banner_and_resets_with_a_reason(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BED-S")
    # a researcher sets this patient's own knee range to 0-20 deg: the first swing passes
    # its mechanical margin (40 deg), a rom_stop at the knee
    patient_id, session_id = _session_of(
        live_server,
        page,
        "BED-S",
        "resa",
        preset="healthy",
        duration_s=60.0,
        scenario={"safety": {"rom_deg": {"knee": [0.0, 20.0]}}},
    )
    page.reload()
    expect(page.locator(tid("workspace"))).to_be_visible()
    page.select_option(tid("patient-select"), str(patient_id))
    page.click(tid(f"session-item-{session_id}"))
    page.click(tid("session-start"))
    banner = page.locator(tid("safety-banner"))
    expect(banner).to_be_visible(timeout=30_000)
    expect(page.locator(tid("safety-banner-cause"))).to_contain_text("at the knee")
    expect(page.locator(tid("safety-banner-cause"))).to_contain_text("°")
    expect(page.locator(tid("safety-banner-cause"))).to_contain_text(
        "the allowed range ends at 20°"
    )
    _wait_text(page, "session-state", "^stopped by safety")
    _wait_text(page, "assistance", "^0$")
    expect(page.locator(tid("session-resume"))).to_be_disabled()
    expect(page.locator(tid("stop-event")).first).to_be_visible()
    page.wait_for_timeout(5000)  # seconds of notices and events later, the stop is still listed
    expect(page.locator(tid("stop-event")).first).to_be_visible()
    page.click(tid("safety-reset"))
    page.click(tid("safety-reset-confirm"))  # no reason yet: refused on the page
    expect(page.locator(tid("safety-reset-error"))).to_contain_text("reason")
    page.fill(tid("safety-reset-reason"), "knee strap re-adjusted, patient checked")
    page.click(tid("safety-reset-confirm"))
    expect(page.locator(tid("message"))).to_contain_text(f"Safety reset for session {session_id}")
    # the cause is still there (this knee swings past 40 deg at every step): it stops again,
    # and the banner is back; a reset never makes the robot ignore its limit
    expect(banner).to_be_visible()
    # the second stop reaches the store within the recorder's flush (0.5 s); on a loaded
    # machine the loop may tick late: wait for it (a gross bound) before stopping
    deadline = time.monotonic() + 15.0
    stops: list[float] = []
    while time.monotonic() < deadline:
        stops = [e["t_s"] for e in _events(live_server, session_id) if e["kind"] == "rom_stop"]
        if len(stops) >= 2:
            break
        time.sleep(0.25)
    page.click(tid("session-stop"))
    assert len(stops) >= 2 and stops[1] > stops[0], stops
    events = _events(live_server, session_id)
    assert any(e["kind"] == "reset" for e in events)
    audit = live_server.client("admin").get(f"/api/admin/audit?session={session_id}")
    assert audit.status_code == 200, audit.text
    assert "knee strap re-adjusted" in audit.text


def _seconds(words: str) -> float:
    """ "1 min 05 s" or "12 s" (bedside.js durationWords) in seconds."""
    m = re.fullmatch(r"(?:(\d+) min )?(\d+) s", words.strip())
    assert m, words
    return 60.0 * int(m.group(1) or 0) + int(m.group(2))


def _walking_and_steps(page: Any) -> tuple[float, int]:
    return (
        _seconds(page.locator(tid("walking-time")).inner_text()),
        int(page.locator(tid("steps")).inner_text()),
    )


def test_a_reload_keeps_the_session_and_a_second_screen_observes(
    live_server: Any, browser: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BED-R")
    # the ramp policy with an 8 s timeout: the reload must come back well within it even on
    # a loaded 2-core machine (the default is 3 s)
    patient_id, session_id = _session_of(
        live_server,
        page,
        "BED-R",
        "thera",
        duration_s=90.0,
        link_loss={"policy": "ramp", "timeout_s": 8.0, "ramp_s": 2.0},
    )
    page.reload()
    expect(page.locator(tid("workspace"))).to_be_visible()
    page.select_option(tid("patient-select"), str(patient_id))
    page.click(tid(f"session-item-{session_id}"))
    _start(page)
    _wait_text(page, "session-state", "^running$")
    page.wait_for_timeout(1500)
    reloaded = time.perf_counter()
    page.reload()
    expect(page.locator(tid("session-id"))).to_have_text(str(session_id))
    expect(page.locator(tid("connection"))).to_have_text("live")
    back_s = time.perf_counter() - reloaded
    page.wait_for_timeout(max(0.0, 9.0 - back_s) * 1000)  # past the 8 s timeout
    walking, steps = _walking_and_steps(page)
    live = api_get(page, f"/sessions/{session_id}")["body"]["live"]
    assert live["link_loss"] == "ok" and live["assistance_scale"] == 1.0, live
    assert not [e for e in _events(live_server, session_id) if e["kind"] == "link_loss"]
    # the reloaded page shows the session's figures, not its own since the reload
    figures = live["figures"]
    assert walking > back_s + 5.0 and abs(walking - figures["walking_time_s"]) < 1.5, figures
    assert steps >= 6 and abs(steps - figures["steps"]) <= 2, (steps, figures)

    # a second screen (its own context: its own tab storage) observes, then takes over
    other = browser.new_context(viewport={"width": 1400, "height": 1000})
    try:
        second = other.new_page()
        log_in(second, live_server.base_url, *therapist)
        second.click(tid(f"live-session-{session_id}"))
        expect(second.locator(tid("control-banner"))).to_be_visible()
        expect(second.locator(tid("session-pause"))).to_be_disabled()
        expect(second.locator(tid("alpha-slider"))).to_be_disabled()
        expect(page.locator(tid("control-banner"))).to_be_hidden()  # the first still controls
        expect(second.locator(tid("steps"))).not_to_have_text("–")
        walking_2, steps_2 = _walking_and_steps(second)
        walking_1, steps_1 = _walking_and_steps(page)
        assert abs(walking_2 - walking_1) <= 2.0 and abs(steps_2 - steps_1) <= 2
        second.click(tid("take-control"))
        expect(second.locator(tid("control-banner"))).to_be_hidden()
        expect(second.locator(tid("session-pause"))).to_be_enabled()
        expect(page.locator(tid("control-banner"))).to_be_visible()
        expect(page.locator(tid("message"))).to_contain_text("took control")
        expect(page.locator(tid("session-pause"))).to_be_disabled()
        second.click(tid("session-stop"))
        expect(second.locator(tid("session-state"))).to_have_text(
            re.compile("^(completed|aborted)$")
        )
    finally:
        other.close()
    print(f"\nreload to live frames again: {back_s:.2f} s")


def _stream(live_server: Any, session_id: int, stop: threading.Event, counts: list[int]) -> None:
    url = telemetry_url(
        live_server, session_id, live_server.token("thera"), rate_hz=50, control="false"
    )
    with open_socket(url) as ws:
        while not stop.is_set():
            try:
                counts[0] += len(frames_of(ws.recv(timeout=1.0)))
            except TimeoutError:
                continue


def test_healthy_walking_with_the_leg_view_and_ten_sockets(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BED-H")
    page.select_option(tid("session-preset"), "healthy")
    session_id = create_session(page, "mpc", duration_s=300.0)
    page.click(tid("viewer-toggle"))  # the leg view on (2D here: WebGL is software)
    expect(page.locator(tid("stick-figure"))).to_be_visible()
    _start(page)
    stop = threading.Event()
    counts = [[0] for _ in range(10)]
    streams = [
        threading.Thread(target=_stream, args=(live_server, session_id, stop, c), daemon=True)
        for c in counts
    ]
    for t in streams:
        t.start()
    fps: list[float] = []
    badges: set[str] = set()
    notices = 0
    try:
        began = time.monotonic()
        while time.monotonic() - began < WALK_S:
            page.wait_for_timeout(500)
            badges.add((page.locator(tid("safety-state")).text_content() or "").strip().lower())
            notices = max(notices, page.locator(f"{tid('safety-notices')} li").count())
            if time.monotonic() - began > 3.0:
                fps.append(float(page.locator(tid("fps")).inner_text()))
    finally:
        stop.set()
        for t in streams:
            t.join(5)
    draws = page.evaluate("() => document.querySelector('[data-testid=\"stick-figure\"]') !== null")
    ticks = api_get(page, f"/sessions/{session_id}")["body"]["live"]["tick"]
    page.click(tid("session-stop"))
    _wait_text(page, "session-state", "^completed$", timeout_ms=30_000)
    session = api_get(page, f"/sessions/{session_id}")["body"]
    print(
        f"\npage socket: median {statistics.median(fps):.0f} frames/s, min {min(fps):.0f}; "
        f"other sockets {[c[0] for c in counts]} frames; recorded {session['recorded_frames']}, "
        f"dropped {session['dropped_frames']}; badges seen {sorted(badges)}"
    )
    assert draws
    assert badges <= {"ok"}, badges  # no warning while a healthy patient walks
    assert notices == 0
    assert statistics.median(fps) >= 45.0, fps
    assert session["dropped_frames"] == 0
    assert session["recorded_frames"] >= ticks >= 0.9 * WALK_S * 200
    assert all(c[0] > 0.8 * (WALK_S - 3) * 50 for c in counts), counts
