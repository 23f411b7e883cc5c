"""The dashboard in a real browser: headless Chromium driving the real server.

A therapist logs in, creates a patient and an MPC session, starts it, watches the live
stream (safety badge "ok" or "warning", frames arriving), moves the α slider until the server
acknowledges, presses E-STOP (the badge turns "estop", the latch shows), resets the latch,
stops the session and downloads a report through the page. A second test checks that the
server's range message for a bad α is shown next to the form, and a third that a researcher
tunes a controller parameter live. Every step goes through the page (``data-testid``
selectors), against the ``live_server`` fixture (tests/conftest.py): uvicorn on loopback with the simulator.

The fixtures (Chromium, a page that fails the test on any script error) are in
``tests/frontend/conftest.py``, the shared steps in ``tests/frontend/pages.py``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from tests.frontend.pages import (
    TIMEOUT_MS,
    api_get,
    create_patient,
    create_session,
    expect,
    log_in,
    number_in,
    origin,
    tid,
)


def test_therapist_runs_a_session_end_to_end(
    live_server: Any, page: Any, foreign_requests: list[str], therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    expect(page.locator(tid("estop"))).to_be_visible()
    expect(page.locator(tid("controller-panel"))).to_be_hidden()  # researcher only

    # the leg view is opt-in: nothing loads until asked; headless Chromium renders WebGL in
    # software, so the page offers the 2D stick figure, and the 3D view one click further
    viewer = api_get(page, "/viewer")["body"]
    assert viewer["enabled"] is True  # live_server serves it (on a free port)
    expect(page.locator(tid("viewer-box"))).to_be_visible()
    assert page.locator(tid("viewer")).get_attribute("src") in (None, "about:blank")
    page.click(tid("viewer-toggle"))
    expect(page.locator(tid("stick-figure"))).to_be_visible()
    expect(page.locator(tid("viewer-note"))).to_contain_text("no graphics hardware")
    page.click(tid("viewer-3d-anyway"))
    expect(page.locator(tid("viewer"))).to_have_attribute("src", viewer["url"])
    page.click(tid("viewer-toggle"))  # off again: the rest of the test needs the CPUs
    expect(page.locator(tid("viewer"))).to_have_attribute("src", "about:blank")

    create_patient(page, "BRW-001")
    session_id = create_session(page, "mpc")

    page.click(tid("session-start"))
    # Spawning the loop takes a second or more: the page says that it is working on it.
    expect(page.locator(tid("message"))).to_have_text("Starting the control loop…")
    expect(page.locator(tid("session-state"))).to_have_text("running")
    expect(page.locator(tid("session-start"))).not_to_have_attribute("aria-busy", "true")
    # ok or warning: the default walk brushes Table 1's range of motion at every step (ankle
    # at toe-off, knee at peak flexion), a warning the supervisor reports but does not act on.
    assisting = re.compile(r"^\s*(ok|warning)\s*$")
    expect(page.locator(tid("safety-state"))).to_have_text(assisting, timeout=TIMEOUT_MS)
    page.wait_for_function(
        "() => Number(document.querySelector('[data-testid=\"fps\"]').textContent) > 0"
    )
    expect(page.locator(tid("connection"))).to_have_text("live")
    # the readouts and the plots show the stream: a finite knee angle, phase in [0, 100]
    page.wait_for_function(
        "() => Number.isFinite(Number(document.querySelector('[data-testid=\"q-deg\"]').textContent))"
    )
    assert 0.0 <= number_in(page, "phase") <= 100.0
    assert page.locator(f"{tid('plot-joint')} option:checked").inner_text() == "knee"

    # α slider: keyboard steps, as a therapist without a mouse would; the server must ack
    alpha_before = api_get(page, f"/sessions/{session_id}")["body"]["alpha"]
    slider = page.locator(tid("alpha-slider"))
    expect(slider).to_be_enabled()
    slider.focus()
    for _ in range(40):
        page.keyboard.press("ArrowRight")
    expect(page.locator(tid("weights-status"))).to_have_text("acknowledged")
    wanted = number_in(page, "alpha-slider-value")
    assert wanted != pytest.approx(alpha_before, rel=1e-3)
    # the page shows the value in force and the server holds it (3 significant digits sent)
    expect(page.locator(tid("alpha-value"))).to_have_text(
        page.locator(tid("alpha-slider-value")).inner_text()
    )
    page.wait_for_function(
        """async ([id, wanted]) => {
            const token = sessionStorage.getItem("exotutor.token");
            const r = await fetch(`/api/sessions/${id}`, {headers: {Authorization: `Bearer ${token}`}});
            const s = await r.json();
            return Math.abs(s.alpha - wanted) <= 1e-6 * wanted;
        }""",
        arg=[session_id, wanted],
        polling=250,
    )

    page.click(tid("session-pause"))
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("^paused"))
    expect(page.locator(tid("session-resume"))).to_be_enabled()
    page.click(tid("session-resume"))
    expect(page.locator(tid("session-state"))).to_have_text("running")

    page.click(tid("estop"))
    expect(page.locator(tid("safety-state"))).to_have_text("estop")
    expect(page.locator(tid("estop-latched"))).to_be_visible()
    expect(page.locator(tid("message"))).to_contain_text(f"E-STOP latched (sessions {session_id})")
    assert api_get(page, "/estop")["body"]["latched"] is True

    page.click(tid("estop-reset"))
    page.click(tid("estop-reset-confirm"))
    expect(page.locator(tid("estop-latched"))).to_be_hidden()
    assert api_get(page, "/estop")["body"]["latched"] is False
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("^paused"))

    expect(page.locator(tid("session-stop"))).to_be_enabled()
    page.click(tid("session-stop"))
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("^(completed|aborted)$"))
    for link in ("report-pdf", "report-csv", "report-json", "telemetry-csv"):
        expect(page.locator(tid(link))).to_be_visible()

    with page.expect_download() as info:
        page.click(tid("report-json"))
    report = json.loads(Path(info.value.path()).read_text())  # fetched with the bearer token
    assert report["session"]["id"] == session_id
    expect(page.locator(tid("report-error"))).to_be_hidden()
    # the patient's progress now has this session, with its knee tracking error
    page.click(tid("progress-toggle"))
    row = page.locator(tid("progress-row-0"))
    expect(row).to_contain_text(str(session_id))
    expect(page.locator(tid("progress-chart-e_rms_deg"))).to_be_visible()

    assert foreign_requests, "the viewer iframe should have been requested"
    # nothing but the 3D view's page behind our own login (no CDN, no other port)
    assert {urlsplit(url).path for url in foreign_requests} == {urlsplit(viewer["url"]).path}
    assert {origin(url) for url in foreign_requests} == {origin(live_server.base_url)}


def test_out_of_range_alpha_shows_the_servers_message(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BRW-002")
    # the site's only device is chosen for the new session
    expect(page.locator(tid("session-device"))).to_have_value("default")
    bounds = page.locator(tid("alpha-bounds")).inner_text()
    assert "therapist" in bounds
    page.select_option(tid("session-controller"), "mpc")
    page.fill(tid("session-alpha"), "1e8")  # a researcher's value, outside the clinical range
    page.click(tid("session-create"))
    error = page.locator(tid("session-error"))
    expect(error).to_be_visible()
    expect(error).to_contain_text("alpha")
    expect(page.locator(tid("session-id"))).to_have_text("–")  # nothing was created

    # Escape is the e-stop key, wherever the focus is (here: the α field)
    page.focus(tid("session-alpha"))
    page.keyboard.press("Escape")
    expect(page.locator(tid("estop-latched"))).to_be_visible()
    assert api_get(page, "/estop")["body"]["latched"] is True
    page.click(tid("estop-reset"))
    page.click(tid("estop-reset-confirm"))
    expect(page.locator(tid("estop-latched"))).to_be_hidden()
    assert api_get(page, "/estop")["body"]["latched"] is False


def test_researcher_tunes_a_controller_parameter(live_server: Any, page: Any) -> None:
    live_server.add_user("rhea", "researcher", "rhea-password-1")
    log_in(page, live_server.base_url, "rhea", "rhea-password-1")
    expect(page.locator(tid("controller-panel"))).to_be_visible()
    create_patient(page, "BRW-003")
    session_id = create_session(page, "mpc")

    # the rows show the session's parameters: edit "horizon" there, or add it
    rows = page.locator(f"{tid('controller-param-rows')} .kv-row")
    names = [rows.nth(i).locator("input").nth(0).input_value() for i in range(rows.count())]
    if "horizon" in names:
        row = rows.nth(names.index("horizon"))
        assert row.locator("input").nth(1).input_value() != "8"
    else:
        page.click(tid("controller-param-add"))
        row = rows.last
        row.locator("input").nth(0).fill("horizon")
    row.locator("input").nth(1).fill("8")
    page.click(tid("controller-apply"))
    expect(page.locator(tid("controller-result"))).to_contain_text('"horizon":8')
    expect(page.locator(tid("controller-error"))).to_be_hidden()
    controller = api_get(page, f"/sessions/{session_id}")["body"]["controller"]
    params = controller.get("params", controller)
    assert params["horizon"] == 8


def test_researcher_applies_the_suggested_settings(live_server: Any, page: Any) -> None:
    """Issue 17: the suggestion beside the settings in force, and its Apply button."""
    live_server.add_user("sid", "researcher", "sid-password-1")
    log_in(page, live_server.base_url, "sid", "sid-password-1")
    create_patient(page, "BRW-017")
    session_id = create_session(page, "mpc")
    expect(page.locator(tid("suggestion-panel"))).to_be_visible()
    expect(page.locator(tid("suggestion-fetch"))).to_be_disabled()  # nothing walked yet
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running")
    # a few steps must be estimated and stored first: ask until the server has them
    reason = page.locator(tid("suggestion-knee-reason"))
    for _ in range(30):
        page.click(tid("suggestion-fetch"))
        page.wait_for_timeout(1000)
        if reason.count():
            break
    expect(reason).to_contain_text("in early swing")
    page.click(tid("suggestion-apply"))
    page.wait_for_timeout(500)
    error = page.locator(tid("suggestion-error"))
    assert not error.is_visible(), error.inner_text()
    expect(page.locator(tid("suggestion-status"))).to_contain_text("Applied")
    suggested = float(page.locator(tid("suggestion-knee-k")).inner_text())  # as applied
    controller = api_get(page, f"/sessions/{session_id}")["body"]["controller"]
    params = controller.get("params", controller)
    applied = params["stiffness_nm_per_rad"][1]
    status = page.locator(tid("suggestion-status")).inner_text()
    if "apply again" in status:  # more than one live step above the live stiffness
        assert 0.0 < applied < suggested and "20 N·m/rad at a time" in status, status
    else:
        assert abs(applied - suggested) < 0.06, status
    page.click(tid("session-stop"))
