"""One safety story on every screen, the e-stop's badge first, and what the therapist needs on
screen: a real Chromium on the real server.

* the event list groups repeats of one kind at one joint into one row with a count and a time
  span, lists one row per stop (the stream's and the REST poll's), says "stopped again" after
  a reset and words a reset (the page's own LivePanel fed the frames' event details);
* a patient's range of motion from the session form stops the session at the knee: the badge
  is red, never grey, the notices never say "assistance continues", and after Reset safety
  the message, the state line, the banner and Resume agree (here: stopped again);
* the top bar, the state pill and the researcher's figures fit on one line at 1280x800 and
  1024x768 (element boxes: no overflow, no wrap), the researcher gets the MCAP download and a
  what-if replay in the session view;
* End on a live slider asks before α jumps to its maximum;
* the screen that observes shows the lost control screen in its badge, not a green "ok";
* each e-stop press turns the badge from the frame that carries it: press → badge times
  (``EXOTUTOR_BADGE_PRESSES`` presses, default 3) are printed with the load average.
"""

from __future__ import annotations

import os
import re
import statistics
from typing import Any

import pytest

from tests.frontend.pages import api_get, create_patient, expect, log_in, tid

PRESSES = int(os.environ.get("EXOTUTOR_BADGE_PRESSES", "3"))
SIZES = ((1280, 800), (1024, 768))
ONE_LINE = (
    "session-state",
    "logout",
    "connection",
    "fps-label",
    "latency-label",
    "run-state",
    "misses",
    "cost-value",
)


@pytest.fixture(scope="module")
def researcher(live_server: Any) -> tuple[str, str]:
    live_server.add_user("rita", "researcher", "rita-password-1")
    return "rita", "rita-password-1"


def _narrow_knee_session(page: Any, code: str, controller: str = "mpc") -> int:
    """A session whose patient's knee range (from the form) is 0-15°: it stops in its first
    swing (the stop sits 20° beyond, the knee swings to about 60°)."""
    create_patient(page, code)
    page.select_option(tid("session-controller"), controller)
    page.fill(tid("session-duration"), "120")
    page.fill(tid("rom-knee-low"), "0")
    page.fill(tid("rom-knee-high"), "15")
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    session_id = int(page.locator(tid("session-id")).inner_text())
    page.click(tid("session-start"))
    expect(page.locator(tid("safety-state"))).to_have_text("stopped", timeout=60_000)
    return session_id


def _boxes(page: Any) -> list[dict[str, Any]]:
    """Each named element's box: whether it overflows (scrollWidth > clientWidth) or wraps
    (more than one line box, or taller than two lines of its font)."""
    return page.evaluate(
        """(names) => names.map((name) => {
            const node = document.querySelector(`[data-testid="${name}"]`);
            if (!node || node.offsetParent === null) return {name, shown: false};
            const style = getComputedStyle(node);
            const line = parseFloat(style.lineHeight) || parseFloat(style.fontSize) * 1.4;
            const range = document.createRange();
            range.selectNodeContents(node);
            const tops = new Set([...range.getClientRects()].map((r) => Math.round(r.top)));
            return {name, shown: true, text: node.textContent,
                    overflow: node.scrollWidth - node.clientWidth,
                    lines: tops.size, height: node.getBoundingClientRect().height, line,
                    right: node.getBoundingClientRect().right, width: innerWidth};
        })""",
        list(ONE_LINE),
    )


def _check_layout(page: Any) -> None:
    for width, height in SIZES:
        page.set_viewport_size({"width": width, "height": height})
        page.wait_for_timeout(300)
        bar = page.evaluate(
            "() => { const b = document.querySelector('.topbar');"
            " return [b.scrollWidth, b.clientWidth, b.getBoundingClientRect().height]; }"
        )
        assert bar[0] <= bar[1], (width, "top bar overflows", bar)
        assert bar[2] < 100, (width, "top bar wrapped", bar)
        for box in _boxes(page):
            if not box["shown"]:
                continue
            assert box["overflow"] <= 0, (width, box)
            assert box["lines"] <= 1, (width, box)
            assert box["right"] <= box["width"], (width, box)


def test_repeats_group_stops_are_one_row_each_and_a_reset_is_in_words(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    # the vocabulary comes with /api/presets, just after the workspace shows
    expect(page.locator(f"{tid('session-preset')} option").first).to_be_attached()
    rows = page.evaluate(
        """async () => {
            const { LivePanel } = await import("/js/live.js");
            const root = document.querySelector('[data-testid="live-panel"]').cloneNode(true);
            document.body.append(root);  // a second panel of its own, fed by hand
            const panel = new LivePanel(root);
            const t0 = new Date(2026, 0, 5, 12, 1, 3).getTime() / 1000;
            const fade = (i) => ({kind: "rom_fade", priority: "medium", joint: "knee",
                                  value: 46.2754, limit: 40, t_s: 10 + i * 0.55, message: ""});
            const warn = (i) => ({...fade(i), kind: "rom_warning", priority: "low", t_s: 10.1 + i * 0.55});
            for (let i = 0; i < 30; i += 1) {
                panel.listDetails([fade(i)], t0 + (i * 16) / 29);
                if (i % 5 === 0) panel.listDetails([warn(i)], t0 + (i * 16) / 29);  // between
            }
            const estop = {kind: "estop", priority: "high", joint: null, value: null, limit: null,
                           t_s: 30.004, message: "e-stop"};
            panel.listDetails([estop], t0 + 20);
            panel.listDetails([estop], t0 + 20);   // the next frame of the same batch
            panel.noteStop({...estop, t_s: 30.0041}); // the REST poll's copy of it
            panel.listDetails([{...estop, t_s: 30.3}], t0 + 20.3);  // the socket and the button
            panel.listDetails([{kind: "reset", priority: "info", joint: null, value: null,
                                limit: null, t_s: 40, message: "reset"}], t0 + 30);
            panel.listDetails([{kind: "rom_stop", priority: "high", joint: "knee", value: 61,
                                limit: 40, t_s: 40.02, message: ""}], t0 + 30);
            const out = [...root.querySelectorAll('[data-testid="safety-events"] li')].map(
                (li) => ({text: li.textContent, kind: li.dataset.kind, count: li.dataset.count}));
            root.remove();
            return out;
        }"""
    )
    kinds = [r["kind"] for r in rows]
    assert kinds == ["rom_stop", "reset", "estop", "rom_fade", "rom_warning"], rows  # newest first
    fade = rows[3]
    assert rows[4]["count"] == "6", rows[4]  # interleaved with the fades, still one row
    assert fade["count"] == "30", fade
    assert "×30, 12:01:03–12:01:19" in fade["text"], fade
    assert "help faded near the end of the allowed range at the knee" in fade["text"], fade
    assert rows[2]["count"] == "2", rows[2]  # two presses while it held: one row, counted
    assert "safety stop reset" in rows[1]["text"], rows[1]
    assert "stopped again: range of motion at the knee: 61°" in rows[0]["text"], rows[0]


def test_a_stop_from_the_form_range_tells_one_story_and_the_bar_fits(
    live_server: Any, page: Any, researcher: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *researcher)
    session_id = _narrow_knee_session(page, "STORY-ROM")
    badge = page.locator(tid("safety-state"))
    colour = badge.evaluate("(b) => getComputedStyle(b).backgroundColor")
    r, g, b = (int(x) for x in re.findall(r"\d+", colour)[:3])
    assert r > 150 and g < 80 and b < 80, colour  # red, not the grey it was
    expect(page.locator(tid("safety-banner-cause"))).to_contain_text("at the knee")
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("^stopped by safety"))
    expect(page.locator(tid("session-resume"))).to_be_disabled()
    for _ in range(10):  # seconds of frames: no notice contradicts the badge
        notices = page.locator(f"{tid('safety-notices')} li").all_inner_texts()
        if (badge.inner_text() or "").strip() == "stopped":
            assert not [n for n in notices if "assistance continues" in n], notices
        page.wait_for_timeout(300)
    page.locator(tid("researcher-panel")).evaluate("(d) => { d.open = true; }")
    _check_layout(page)  # with the long state pill and the researcher's figures
    page.set_viewport_size({"width": 1400, "height": 1000})

    page.click(tid("safety-reset"))
    page.fill(tid("safety-reset-reason"), "knee strap re-adjusted")
    page.click(tid("safety-reset-confirm"))
    message = page.locator(tid("message"))
    expect(message).to_contain_text(f"Safety reset for session {session_id}")
    # the knee swings past its limit at every step: the stop comes back, and every part of
    # the screen says the same
    expect(message).to_contain_text("stopped again", timeout=15_000)
    expect(page.locator(tid("safety-banner-cause"))).to_contain_text("Stopped again")
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("^stopped again"))
    expect(page.locator(tid("session-resume"))).to_be_disabled()
    expect(page.locator(f"{tid('safety-events')} li", has_text="stopped again")).to_have_count(
        1, timeout=10_000
    )
    expect(page.locator(f"{tid('safety-events')} li", has_text="safety stop reset")).to_have_count(
        1
    )

    page.click(tid("session-stop"))
    expect(page.locator(tid("session-state"))).to_have_text(re.compile("completed|ended"))
    expect(page.locator(tid("telemetry-mcap"))).to_be_visible()
    with page.expect_download() as download:
        page.click(tid("telemetry-mcap"))
    assert download.value.suggested_filename.endswith(".mcap")
    expect(page.locator(tid("replay-panel"))).to_be_visible()
    page.fill(tid("replay-alpha"), "2000")
    page.click(tid("replay-run"))
    expect(page.locator(tid("replay-status"))).to_have_text("Replay done.", timeout=120_000)
    expect(page.locator(f"{tid('replay-result')} li").first).to_contain_text("predicted")


def test_end_on_the_guidance_slider_asks_before_alpha_jumps(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "STORY-JUMP")
    page.select_option(tid("session-controller"), "mpc")
    page.fill(tid("session-duration"), "120")
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    session_id = int(page.locator(tid("session-id")).inner_text())
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running", timeout=60_000)
    slider = page.locator(tid("alpha-slider"))
    expect(slider).to_be_enabled()
    before = api_get(page, f"/sessions/{session_id}")["body"]["alpha"]
    top = api_get(page, "/presets")["body"]["bounds"]["alpha"]["therapist"][1]
    try:
        slider.focus()
        page.keyboard.press("End")
        ask = page.locator(tid("weights-jump-ask"))
        expect(ask).to_be_visible()
        expect(page.locator(tid("weights-jump-text"))).to_contain_text("guidance α")
        page.wait_for_timeout(1000)
        assert api_get(page, f"/sessions/{session_id}")["body"]["alpha"] == before  # not sent
        page.click(tid("weights-jump-no"))
        expect(ask).to_be_hidden()
        slider.focus()
        page.keyboard.press("End")
        page.click(tid("weights-jump-yes"))
        expect(page.locator(tid("weights-status"))).to_have_text("acknowledged")
        assert api_get(page, f"/sessions/{session_id}")["body"]["alpha"] == pytest.approx(top)
    finally:
        page.click(tid("session-stop"))


def test_the_observer_badge_shows_the_lost_control_screen(
    live_server: Any, browser: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "STORY-LINK")
    page.select_option(tid("session-controller"), "fixed")
    page.select_option(tid("session-link-loss"), "ramp")  # this server's default holds
    page.fill(tid("session-duration"), "120")
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    session_id = int(page.locator(tid("session-id")).inner_text())
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running", timeout=60_000)
    other = browser.new_context(viewport={"width": 1400, "height": 1000})
    try:
        second = other.new_page()
        log_in(second, live_server.base_url, *therapist)
        second.click(tid(f"live-session-{session_id}"))
        expect(second.locator(tid("control-banner"))).to_be_visible()
        badge = second.locator(tid("safety-state"))
        expect(badge).to_have_text(re.compile(r"^\s*(ok|warning)\s*$"))
        page.context.close()  # the controlling screen goes: its heartbeats stop
        expect(badge).to_have_text(re.compile("control screen lost"), timeout=20_000)
        expect(badge).to_have_class(re.compile("badge-linkloss-(held|fading|off)"))
        try:
            expect(badge).to_have_text("control screen lost — no assistance", timeout=20_000)
        except AssertionError:
            live = api_get(second, f"/sessions/{session_id}")["body"]["live"]
            shown = second.locator(tid("assistance")).inner_text()
            raise AssertionError((live, shown)) from None
        expect(badge).to_have_class(re.compile("badge-linkloss-off"))
        second.click(tid("take-control"))
        second.click(tid("session-stop"))
        expect(second.locator(tid("session-state"))).to_have_text(re.compile("completed|ended"))
    finally:
        other.close()


def test_each_estop_press_turns_the_badge_from_its_frame(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "STORY-ESTOP")
    page.select_option(tid("session-controller"), "mpc")
    page.fill(tid("session-duration"), "600")
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running", timeout=60_000)
    badge = page.locator(tid("safety-state"))
    page.evaluate(
        """() => {
            const badge = document.querySelector('[data-testid="safety-state"]');
            window.badgeTimes = [];
            new MutationObserver(() => {
                if (badge.textContent === "estop" && window.pressedAt !== null) {
                    window.badgeTimes.push(performance.now() - window.pressedAt);
                    window.pressedAt = null;
                }
            }).observe(badge, {childList: true, characterData: true, subtree: true});
            window.pressedAt = null;
            document.addEventListener("keydown", (e) => {
                if (e.key === "Escape") window.pressedAt = performance.now();
            }, {capture: true});
        }"""
    )
    try:
        for press in range(PRESSES):
            expect(badge).to_have_text(re.compile(r"^\s*(ok|warning)\s*$"), timeout=20_000)
            page.keyboard.press("Escape")
            expect(badge).to_have_text("estop", timeout=5_000)
            expect(page.locator(f"{tid('safety-events')} li[data-kind='estop']")).to_have_count(
                press + 1
            )
            page.click(tid("estop-reset"))
            page.click(tid("estop-reset-confirm"))
            expect(page.locator(tid("session-resume"))).to_be_enabled()
            page.click(tid("session-resume"))
            expect(page.locator(tid("session-state"))).to_have_text("running")
        times = page.evaluate("() => window.badgeTimes")
    finally:
        if api_get(page, "/estop")["body"]["latched"]:
            page.click(tid("estop-reset"))
            page.click(tid("estop-reset-confirm"))
        page.click(tid("session-stop"))
    assert len(times) == PRESSES, times
    load = os.getloadavg()
    print(
        f"\npress -> badge over {PRESSES} presses: median {statistics.median(times):.0f} ms, "
        f"max {max(times):.0f} ms; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        f"on {os.cpu_count()} CPUs"
    )
    assert max(times) < 1000.0, times
