"""The clinic's screens in a real browser (headless Chromium against the real server): the
live view at 1280×800 (badge, controls and the three charts on one screen, the effort
gauges, zoom and look-back on the charts), the end-of-session summary with notes and
sign-off, the two-page clinical report, repeating the last session's settings, comparing two
sessions, discarding a session that never started, the tablet layout at 1024×768 (live panel
first, touch targets of 44 px or more), the progress view, and the admin's screens and the
offline API docs.

One Chromium and one server for the module (``live_server``, tests/conftest.py); the tests
run in order and share the patient and sessions the first one makes.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import pypdf
import pytest

from backend.devserver import PASSWORD
from tests.frontend.pages import TIMEOUT_MS, api_get, create_patient, expect, log_in, tid

PATIENT = "CLN-001"
SCRIPT_ERRORS: list[str] = []


@pytest.fixture(scope="module")
def clinic_user(live_server: Any) -> tuple[str, str]:
    live_server.add_user("clara", "therapist", "clara-password-1")
    return "clara", "clara-password-1"


def new_page(browser: Any, live_server: Any, width: int, height: int, **options: Any) -> Any:
    """A page that refuses any request off our server (recording those off this host) and
    records script errors."""
    context = browser.new_context(
        accept_downloads=True, viewport={"width": width, "height": height}, **options
    )
    server = urlsplit(live_server.base_url).netloc
    foreign: list[str] = []

    def only_ours(route: Any) -> None:
        url = urlsplit(route.request.url)
        if url.netloc == server:
            route.continue_()
        else:  # the 3D view (its own port on this host) is refused too: WebGL costs seconds
            if url.hostname not in ("127.0.0.1", "localhost"):
                foreign.append(route.request.url)  # a CDN: the clinic reaches none
            route.abort()

    context.route("**/*", only_ours)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.on("pageerror", lambda exc: SCRIPT_ERRORS.append(f"page error: {exc}"))
    page.foreign = foreign  # type: ignore[attr-defined]
    return page


@pytest.fixture(autouse=True)
def no_script_errors() -> Iterator[None]:
    SCRIPT_ERRORS.clear()
    yield
    assert not SCRIPT_ERRORS, SCRIPT_ERRORS


def inside(box: dict[str, float], width: int, height: int) -> bool:
    return (
        box["x"] >= 0
        and box["y"] >= 0
        and box["x"] + box["width"] <= width + 0.5
        and box["y"] + box["height"] <= height + 0.5
    )


def text_number(page: Any, name: str) -> float:
    return float(page.locator(tid(name)).inner_text().replace("–", "nan"))


def wait_number(page: Any, name: str, minimum: float = 0.0) -> None:
    page.wait_for_function(
        """([id, minimum]) => {
            const v = Number(document.querySelector(`[data-testid="${id}"]`).textContent);
            return Number.isFinite(v) && v >= minimum;
        }""",
        arg=[name, minimum],
    )


def start_session(page: Any, duration_s: float) -> int:
    page.select_option(tid("session-controller"), "mpc")
    page.fill(tid("session-duration"), str(duration_s))
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    session_id = int(page.locator(tid("session-id")).inner_text())
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running", timeout=90_000)
    return session_id


def test_live_view_summary_signoff_report_repeat_compare_discard(
    browser: Any, live_server: Any, clinic_user: tuple[str, str]
) -> None:
    page = new_page(browser, live_server, 1280, 800)
    log_in(page, live_server.base_url, *clinic_user)
    create_patient(page, PATIENT)
    first = start_session(page, 300.0)

    # the bedside figures and the knee's effort gauge fill in as steps finish
    wait_number(page, "steps", 4)
    wait_number(page, "effort-value-knee", 1)
    effort = text_number(page, "effort-value-knee")
    assert 0 < effort < 100 and text_number(page, "robot-share-knee") == 100 - effort
    wait_number(page, "cadence", 1)
    assert text_number(page, "distance") > 0 and text_number(page, "assistance") >= 0
    expect(page.locator(tid("walking-time"))).to_have_text(re.compile(r"\d+ s"))
    expect(page.locator(tid("researcher-panel"))).to_be_hidden()  # a therapist's screen

    # 1280x800: badge, controls and the three charts on one screen, nothing scrolled
    page.screenshot(path=str(live_server.log_path.parent / "live-1280x800.png"))
    assert page.evaluate("window.scrollY") == 0
    for name in ("safety-state", "session-stop", "plot-angle", "plot-torque", "plot-stiffness"):
        box = page.locator(tid(name)).bounding_box()
        assert box is not None and inside(box, 1280, 800), (name, box)

    # the charts: a drag zooms and holds the view, look back, back to live
    plot = page.locator(f"{tid('plot-angle')} .u-over")
    box = plot.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, box["y"] + box["height"] / 2, steps=5)
    page.mouse.up()
    expect(page.locator(tid("chart-follow"))).to_be_visible()
    expect(page.locator(tid("chart-mode"))).to_contain_text("held")
    page.locator(tid("chart-scroll")).fill("0")  # back to the start of the session
    assert "held: " in page.locator(tid("chart-mode")).inner_text()
    legend = page.locator(f"{tid('plot-angle')} .u-legend")
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
    expect(legend).to_contain_text("angle")  # the cursor readout
    page.click(tid("chart-follow"))
    expect(page.locator(tid("chart-mode"))).to_have_text("live: last 10 s")

    page.click(tid("session-stop"))
    expect(page.locator(tid("session-state"))).to_have_text("completed", timeout=30_000)

    # the end-of-session summary, notes and sign-off
    expect(page.locator(tid("summary-panel"))).to_be_visible()
    expect(page.locator(tid("summary-steps"))).to_contain_text(re.compile(r"\d"))
    expect(page.locator(tid("summary-joint-knee"))).to_contain_text("°")
    expect(page.locator(tid("summary-effort_pct"))).to_contain_text("%")
    page.fill(tid("session-notes"), "Walked steadily; knee flexion better in late swing.")
    page.click(tid("notes-save"))
    expect(page.locator(tid("signoff-status"))).to_have_text("Notes saved.")
    page.click(tid("signoff"))
    expect(page.locator(tid("signoff-status"))).to_contain_text(f"Signed off by {clinic_user[0]}")
    expect(page.locator(tid("session-notes"))).to_have_attribute("readonly", "")
    assert api_get(page, f"/sessions/{first}/summary")["body"]["signed_off_by"] == clinic_user[0]

    # the clinical report: two pages, with a progress indicator while it builds
    page.evaluate(
        """() => { window.sawProgress = false;
            new MutationObserver(() => { if (!document.querySelector('[data-testid="report-progress"]').hidden) window.sawProgress = true; })
              .observe(document.querySelector('[data-testid="report-progress"]'), {attributes: true}); }"""
    )
    with page.expect_download() as info:
        page.click(tid("report-pdf"))
    pdf = pypdf.PdfReader(io.BytesIO(open(info.value.path(), "rb").read()))  # noqa: SIM115
    assert len(pdf.pages) == 2
    text = "".join(p.extract_text() for p in pdf.pages)
    assert (
        PATIENT in text and "Walked steadily" in text and f"Signed off by {clinic_user[0]}" in text
    )
    assert page.evaluate("window.sawProgress") is True
    expect(page.locator(tid("report-progress"))).to_be_hidden()

    # repeat the last session's settings, run a second session to its planned end
    page.fill(tid("session-speed"), "3")
    page.fill(tid("session-duration"), "77")
    page.click(tid("session-repeat"))
    expect(page.locator(tid("repeat-status"))).to_contain_text(f"session {first}")
    assert float(page.locator(tid("session-speed")).input_value()) == pytest.approx(1.9)
    assert float(page.locator(tid("session-duration")).input_value()) == 300.0
    second = start_session(page, 6.0)
    expect(page.locator(tid("session-state"))).to_have_text("completed", timeout=60_000)

    # compare the two side by side
    expect(page.locator(tid("summary-panel"))).to_be_visible()
    page.select_option(tid("compare-select"), str(first))
    page.click(tid("compare-button"))
    table = page.locator(tid("compare-table"))
    expect(table).to_contain_text(f"Session {second}")
    expect(table).to_contain_text(f"Session {first}")
    expect(table).to_contain_text("knee tracking error")
    compared = page.evaluate(
        """() => Object.fromEntries([...document.querySelectorAll('[data-testid="compare-table"] tbody tr')]
             .map((tr) => [tr.cells[0].textContent, tr.cells[1].textContent]))"""
    )  # this session's column

    # discard a session that never started
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    never = int(page.locator(tid("session-id")).inner_text())
    expect(page.locator(tid("session-discard"))).to_be_enabled()
    page.click(tid("session-discard"))
    expect(page.locator(tid("message"))).to_contain_text(f"Session {never} discarded")
    expect(page.locator(tid(f"session-item-{never}"))).to_have_count(0)
    assert api_get(page, f"/sessions/{never}")["status"] == 404

    # the progress view: full width, by date, knee and ankle, the change table with arrows
    page.click(tid("progress-toggle"))
    expect(page.locator(tid("setup-panel"))).to_be_hidden()
    expect(page.locator(tid("progress-chart-e_rms_deg-knee"))).to_be_visible()
    expect(page.locator(tid("progress-chart-e_rms_deg-ankle"))).to_be_visible()
    expect(page.locator(tid("progress-chart-effort-knee"))).to_be_visible()
    width = page.locator(tid("progress-panel")).bounding_box()["width"]
    assert width > 1200, width
    changes = page.locator(tid("progress-changes"))
    expect(changes).to_contain_text("Tracking error, knee")
    expect(changes).to_contain_text(re.compile("[▲▼=]"))
    expect(changes).to_contain_text("°")
    assert page.locator(f"{tid('progress-changes')} tr").count() <= 12
    # one name per controller, and the same figures as Compare for the same session
    shown = page.evaluate(
        """(sid) => { const t = document.querySelector('[data-testid="progress-table"]');
             const heads = [...t.tHead.rows[0].cells].map((c) => c.textContent);
             const row = [...t.tBodies[0].rows].find((r) => r.cells[0].textContent === String(sid));
             return Object.fromEntries(heads.map((h, i) => [h, row.cells[i].textContent])); }""",
        second,
    )
    assert shown["Help"] == "assist-as-needed (MPC)", shown
    for joint in ("knee", "ankle"):
        assert shown[f"{joint} tracking error (°)"] + " °" == compared[f"{joint} tracking error"]
    assert shown["knee patient effort (%)"] + " %" == compared["knee patient effort"]
    page.screenshot(path=str(live_server.log_path.parent / "progress-1280x800.png"))
    assert not page.foreign  # type: ignore[attr-defined]
    page.context.close()


def test_tablet_layout_puts_the_live_panel_first_with_44px_targets(
    browser: Any, live_server: Any, clinic_user: tuple[str, str]
) -> None:
    page = new_page(browser, live_server, 1024, 768, has_touch=True, is_mobile=False)
    log_in(page, live_server.base_url, *clinic_user)
    page.select_option(tid("patient-select"), label=f"{PATIENT} · born 1961 · left side")
    page.locator('[data-testid^="session-item-"]').first.click()
    expect(page.locator(tid("summary-panel"))).to_be_visible()
    page.evaluate("window.scrollTo(0, 0)")  # the list item clicked is below the live panel
    live = page.locator(tid("live-panel")).bounding_box()
    setup = page.locator(tid("setup-panel")).bounding_box()
    assert live["y"] < setup["y"], (live, setup)  # the live panel first
    assert inside(page.locator(tid("safety-state")).bounding_box(), 1024, 768)
    small = page.evaluate(
        """() => [...document.querySelectorAll(
                '[data-testid="live-panel"] :is(button, input, select, textarea, a[role="button"], summary)')]
            .filter((e) => e.offsetParent !== null)
            .map((e) => [e.dataset.testid || e.tagName, e.getBoundingClientRect().height])
            .filter(([, h]) => h < 44)"""
    )
    assert not small, small
    page.screenshot(path=str(live_server.log_path.parent / "summary-1024x768.png"), full_page=True)
    page.context.close()


def test_admin_manages_users_reads_the_audit_log_and_the_offline_docs(
    browser: Any, live_server: Any
) -> None:
    page = new_page(browser, live_server, 1280, 800)
    log_in(page, live_server.base_url, "admin", PASSWORD)
    page.click(tid("nav-admin"))
    page.fill(tid("admin-add-username"), "newbie")
    page.select_option(tid("admin-add-role"), "therapist")
    page.fill(tid("admin-add-password"), "newbie-password-1")
    page.click(tid("admin-add-submit"))
    expect(page.locator(tid("admin-state-newbie"))).to_have_text("active")
    # one site on this server: the new user is a member of it, and the sites table shows it
    expect(page.locator(tid("admin-sites-newbie"))).to_have_value("default")
    expect(page.locator(tid("admin-site-default"))).to_be_visible()

    def login_status(password: str) -> int:
        return page.evaluate(
            """async (password) => (await fetch("/api/auth/token", {method: "POST",
                 body: new URLSearchParams({username: "newbie", password})})).status""",
            password,
        )

    assert login_status("newbie-password-1") == 200
    page.click(tid("admin-disable-newbie"))
    expect(page.locator(tid("admin-state-newbie"))).to_have_text("disabled")
    assert login_status("newbie-password-1") in (401, 403)
    page.click(tid("admin-enable-newbie"))
    expect(page.locator(tid("admin-state-newbie"))).to_have_text("active")
    page.fill(tid("admin-password-newbie"), "another-password-2")
    page.click(tid("admin-reset-newbie"))
    expect(page.locator(tid("admin-status"))).to_contain_text("Password of newbie set")
    assert login_status("another-password-2") == 200
    page.select_option(tid("admin-role-newbie"), "researcher")
    expect(page.locator(tid("admin-status"))).to_contain_text("newbie is now researcher")
    roles = {u["username"]: u["role"] for u in api_get(page, "/users/accounts")["body"]}
    assert roles["newbie"] == "researcher"

    # the audit log, filtered: the sign-off of the first test is there, by its user
    page.fill(tid("audit-action"), "sign_off")
    page.click(tid("audit-apply"))
    rows = page.locator(f"{tid('audit-rows')} tr")
    expect(rows.first).to_contain_text("sign_off")
    expect(rows.first).to_contain_text("clara")
    page.fill(tid("audit-user"), "nobody-at-all")
    page.click(tid("audit-apply"))
    expect(rows.first).to_contain_text("Nothing matches.")
    expect(page.locator(tid("running-sessions"))).to_contain_text("No session is running.")

    # the API docs, from the server alone
    page.goto(live_server.base_url + "/docs/")
    expect(page.locator(".swagger-ui .info .title")).to_contain_text("exotutor")
    expect(page.locator(".swagger-ui .opblock-tag").first).to_be_visible()
    assert not page.foreign  # type: ignore[attr-defined]
    page.context.close()
