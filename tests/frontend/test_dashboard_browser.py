"""The dashboard in a real browser: headless Chromium driving the real server.

A therapist logs in, creates a patient and an MPC session, starts it, watches the live
stream (safety badge "ok" or "warning", frames arriving), moves the α slider until the server
acknowledges, presses E-STOP (the badge turns "estop", the latch shows), resets the latch,
stops the session and downloads a report through the page. A second test checks that the
server's range message for a bad α is shown next to the form, and a third that a researcher
tunes a controller parameter live. Every step goes through the page (``data-testid``
selectors), against the ``live_server`` fixture (tests/conftest.py): uvicorn on loopback with the simulator.

Playwright drives Debian's ``/usr/bin/chromium`` (its own browser download does not work
on these machines); without either, the tests skip and say why.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
]
TIMEOUT_MS = 20_000
"""Longest wait for one thing to show (a loop starting, a stream arriving), ms."""

sync_api = pytest.importorskip(
    "playwright.sync_api", reason="playwright is not installed (pip install playwright)"
)
if not CHROMIUM.exists():
    pytest.skip(
        f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)",
        allow_module_level=True,
    )

expect = sync_api.expect
expect.set_options(timeout=TIMEOUT_MS)


def tid(name: str) -> str:
    return f'[data-testid="{name}"]'


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One Chromium for the module (a launch takes seconds of the two cores)."""
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        try:
            yield browser
        finally:
            browser.close()


def origin(url: str) -> str:
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"


@pytest.fixture
def foreign_requests() -> list[str]:
    """URLs the page asked for outside our server (blocked: the clinic reaches no CDN), and
    the 3D view's page (blocked too, see ``page``)."""
    return []


@pytest.fixture
def page(browser: Any, live_server: Any, foreign_requests: list[str]) -> Iterator[Any]:
    """A fresh page that records every script error; a test fails if the page had any.

    Requests to anything but the server are recorded and refused, and so is the 3D view's
    page (``/viewer/``, relayed by the server): its WebGL scene, drawn in software here, would
    cost seconds of the two CPUs; that the page embeds it is checked on the iframe's address.
    """
    context = browser.new_context(accept_downloads=True, viewport={"width": 1400, "height": 1000})
    server = origin(live_server.base_url)

    def only_our_server(route: Any) -> None:
        url = route.request.url
        if origin(url) == server and not urlsplit(url).path.startswith("/viewer/"):
            route.continue_()
        else:
            foreign_requests.append(url)
            route.abort()

    context.route("**/*", only_our_server)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
    page.on(
        "console",
        lambda msg: (
            errors.append(f"console {msg.type}: {msg.text}") if msg.type == "error" else None
        ),
    )
    try:
        yield page
    finally:
        context.close()
    # A 4xx the page asked for and showed (a refused α) is logged by Chromium as a failed
    # resource; only script errors count.
    script_errors = [e for e in errors if "Failed to load resource" not in e]
    assert not script_errors, script_errors


def log_in(page: Any, base_url: str, username: str, password: str) -> None:
    """Log in through the form; the workspace shows and names the user."""
    page.goto(base_url + "/")
    expect(page.locator(tid("estop"))).to_be_visible()  # on the login form too
    page.fill(tid("login-username"), username)
    page.fill(tid("login-password"), password)
    page.click(tid("login-submit"))
    expect(page.locator(tid("workspace"))).to_be_visible()
    expect(page.locator(tid("current-user"))).to_contain_text(username)


def create_patient(page: Any, code: str) -> None:
    page.click(tid("patient-new"))
    page.fill(tid("patient-code"), code)
    page.fill(tid("patient-birth-year"), "1961")
    page.fill(tid("patient-height"), "1.74")
    page.fill(tid("patient-mass"), "78")
    page.select_option(tid("patient-affected-side"), "left")
    page.click(tid("patient-submit"))
    expect(page.locator(tid("patient-form"))).to_be_hidden()
    selected = page.locator(f"{tid('patient-select')} option:checked")
    expect(selected).to_contain_text(code)


def create_session(page: Any, controller: str, duration_s: float = 120.0) -> int:
    page.select_option(tid("session-controller"), controller)
    page.fill(tid("session-duration"), str(duration_s))
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    return int(page.locator(tid("session-id")).inner_text())


def api_get(page: Any, path: str) -> Any:
    """GET through the page's own token: what the server holds, not what the page shows."""
    return page.evaluate(
        """async (path) => {
            const token = sessionStorage.getItem("exotutor.token");
            const r = await fetch("/api" + path, {headers: {Authorization: `Bearer ${token}`}});
            return {status: r.status, body: await r.json()};
        }""",
        path,
    )


def number_in(page: Any, name: str) -> float:
    text = page.locator(tid(name)).inner_text()
    return float(text.replace("–", "nan"))


@pytest.fixture(scope="module")
def therapist(live_server: Any) -> tuple[str, str]:
    """A therapist's name and password (added once: the CLI takes seconds)."""
    live_server.add_user("tess", "therapist", "tess-password-1")
    return "tess", "tess-password-1"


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
    expect(reason).to_contain_text("knee stiffness in")
    suggested = float(page.locator(tid("suggestion-knee-k")).inner_text())
    page.click(tid("suggestion-apply"))
    expect(page.locator(tid("suggestion-status"))).to_contain_text("Applied")
    expect(page.locator(tid("suggestion-error"))).to_be_hidden()
    controller = api_get(page, f"/sessions/{session_id}")["body"]["controller"]
    params = controller.get("params", controller)
    assert abs(params["stiffness_nm_per_rad"][1] - suggested) < 0.06
    page.click(tid("session-stop"))
