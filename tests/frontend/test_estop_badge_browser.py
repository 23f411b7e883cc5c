"""The safety badge follows every e-stop, whoever pressed it: a real browser on the real server.

A therapist runs a session; the e-stop is pressed again and again, by the page's button, by
its Escape key and by the hardware button's datagram (a press the page did not make), and
each time the badge must turn "estop" from the live stream (not a greyed, stale badge), the
latch must show, and after the reset and Resume the badge must come back to "ok"/"warning".
Every press is also checked on the server: the loop acknowledged it with the value 1. A
script error at any moment fails the cycle it happened in (a dead drawing loop or socket
handler is what would leave a badge showing the last "ok").

``EXOTUTOR_BROWSER_ESTOPS`` presses (default 3: one of each kind).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from backend.estop_listener import SOCKET_NAME, press_button
from tests.frontend.pages import (
    api_get,
    create_patient,
    create_session,
    expect,
    log_in,
    tid,
)

CYCLES = int(os.environ.get("EXOTUTOR_BROWSER_ESTOPS", "3"))
BADGE_MS = 5_000
"""Gross bound for the badge to follow a press (a stall, not a speed figure)."""
ASSISTING = re.compile(r"^\s*(ok|warning)\s*$")


def test_the_badge_turns_estop_at_every_press_whoever_pressed(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BRW-ESTOP")
    session_id = create_session(page, "mpc", duration_s=600.0)
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running")
    badge = page.locator(tid("safety-state"))
    expect(badge).to_have_text(ASSISTING)
    button = Path(live_server.env["EXOTUTOR_DATA_DIR"]) / SOCKET_NAME
    try:
        for cycle in range(CYCLES):
            how = ("click", "button", "key")[cycle % 3]
            if how == "click":
                page.click(tid("estop"))
            elif how == "key":
                page.keyboard.press("Escape")
            else:
                answer = press_button(button, "browser test")
                assert answer["ok"] and str(session_id) in answer["generations"], answer
            expect(badge).to_have_text("estop", timeout=BADGE_MS)
            expect(badge).not_to_have_class(re.compile("badge-stale"))  # from the stream
            expect(page.locator(tid("estop-latched"))).to_be_visible()
            acked = api_get(page, "/estop")["body"]["acknowledged"][str(session_id)]
            assert acked["estop"] is True, (how, acked)
            assert not errors, (how, errors)

            page.click(tid("estop-reset"))
            page.click(tid("estop-reset-confirm"))
            expect(page.locator(tid("estop-latched"))).to_be_hidden()
            expect(page.locator(tid("session-resume"))).to_be_enabled()
            page.click(tid("session-resume"))
            expect(page.locator(tid("session-state"))).to_have_text("running")
            expect(badge).to_have_text(ASSISTING, timeout=BADGE_MS)
            assert not errors, (how, errors)
    finally:
        if api_get(page, "/estop")["body"]["latched"]:
            page.click(tid("estop-reset"))
            page.click(tid("estop-reset-confirm"))
        page.click(tid("session-stop"))
