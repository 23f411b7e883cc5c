"""A long session through the real server with the dashboard open (``make long-session``).

The loop's acceptance runs (``make loop-check``) time the loop process alone; this one runs
what a clinic runs: ``exotutor serve`` (SQLite, the e-stop listener, the recorder), a
Chromium page that logs in, creates the session, starts it and stays open as its controlling
screen, and the loop on the CAN emulator at ``--rate`` for ``--minutes``. Every second the
live status is read over HTTP (tick, misses, safety state); progress is printed every 30 s.
The machine's floor (a do-nothing loop with the same pacer and priority) is measured for a
minute before and a minute after, so the session's misses are read against it.

``python -m benchmarks.long_session [--rate 1000] [--minutes 10] [--plant can-emulator]
[--json]``. The exit status is 1 when the session does not end ``completed`` with its safety
state ``ok``. The 3D view's page is not loaded (WebGL drawn in software would take seconds
of the two CPUs every second; a clinic PC draws it on its graphics card).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from backend.devserver import PASSWORD, start_server, stop_server
from controller.bench.loop import floor_loop

FLOOR_S = 60.0
"""Seconds of floor before and after the session."""


def _floor(rate_hz: float, seconds: float) -> dict[str, Any]:
    ticks = int(rate_hz * seconds)
    try:
        out = floor_loop(rate_hz, ticks, realtime_priority=50)
    except Exception:  # no real-time priority here: the floor as the loop gets it
        out = floor_loop(rate_hz, ticks)
    return {"ticks": out["ticks"], "misses": out["misses"]}


def _browser_session(base_url: str, minutes: float) -> tuple[Any, Any, int]:
    """Log in, create a patient and an MPC session of ``minutes`` and start it, on a page."""
    from tests.frontend.pages import (
        CHROMIUM,
        CHROMIUM_ARGS,
        MISSING,
        create_patient,
        create_session,
        expect,
        log_in,
        sync_api,
        tid,
    )

    if MISSING is not None:
        raise SystemExit(f"long session: {MISSING}")
    playwright = sync_api.sync_playwright().start()
    browser = playwright.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
    )
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.route("**/viewer/**", lambda route: route.abort())
    page = context.new_page()
    page.set_default_timeout(60_000)
    log_in(page, base_url, "tess", PASSWORD)
    create_patient(page, "LONG-1")
    session_id = create_session(page, "mpc", duration_s=minutes * 60.0)
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running", timeout=180_000)
    return playwright, browser, session_id


def run(rate_hz: float, minutes: float, plant: str, floor_s: float = FLOOR_S) -> dict[str, Any]:
    """One long session; its figures beside the floor's (``floor_s`` before and after)."""
    before = _floor(rate_hz, floor_s)
    tmp = Path(tempfile.mkdtemp(prefix="exotutor-long-"))
    server = start_server(
        tmp,
        {"EXOTUTOR_LOOP_RATE_HZ": f"{rate_hz:g}", "EXOTUTOR_PLANT": plant},
    )
    playwright = browser = None
    samples: list[dict[str, Any]] = []
    try:
        server.add_user("tess", "therapist")
        api = server.client("tess")
        playwright, browser, sid = _browser_session(server.base_url, minutes)
        started = time.monotonic()
        next_print = started
        while True:
            body = api.get(f"/api/sessions/{sid}").json()
            live = body.get("live")
            if live:
                samples.append(live)
            if body["state"] not in ("running", "paused", "starting"):
                break
            if time.monotonic() >= next_print and live:
                print(
                    f"{time.monotonic() - started:6.0f} s  tick {live['tick']:>8}  misses "
                    f"{live['misses']:>5}  safety {live['safety_state']:<8} load "
                    f"{os.getloadavg()[0]:.2f}",
                    file=sys.stderr,
                    flush=True,
                )
                next_print += 30.0
            time.sleep(1.0)
        report = api.get(f"/api/sessions/{sid}/report.json").json()
    finally:
        if browser is not None:
            browser.close()
            playwright.stop()
        stop_server(server)
    after = _floor(rate_hz, floor_s)
    last = samples[-1] if samples else {}
    safety_events = report.get("safety_events", [])
    return {
        "rate_hz": rate_hz,
        "minutes": minutes,
        "plant": plant,
        "state": body["state"],
        "end_reason": body.get("end_reason"),
        "safety_state": last.get("safety_state"),
        "ticks": last.get("tick"),
        "misses": last.get("misses"),
        "safety_events": safety_events,
        "floor_ticks": before["ticks"] + after["ticks"],
        "floor_misses": before["misses"] + after["misses"],
        "load_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz")
    parser.add_argument("--minutes", type=float, default=10.0, help="session length, min")
    parser.add_argument("--plant", default="can-emulator", choices=("sim", "can-emulator"))
    parser.add_argument("--floor-s", type=float, default=FLOOR_S, help="floor before and after, s")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    out = run(args.rate, args.minutes, args.plant, args.floor_s)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        ticks = out["ticks"] or 0
        share = 100.0 * (out["misses"] or 0) / max(ticks, 1)
        floor_share = 100.0 * out["floor_misses"] / max(out["floor_ticks"], 1)
        print(
            f"{out['rate_hz']:g} Hz, {out['minutes']:g} min on {out['plant']}: session "
            f"{out['state']} ({out['end_reason']}), safety {out['safety_state']}, misses "
            f"{out['misses']} of {ticks} ({share:.3f} %), floor {out['floor_misses']} of "
            f"{out['floor_ticks']} ({floor_share:.3f} %), load {out['load_1min']:.2f}, "
            f"safety events {len(out['safety_events'])}"
        )
    ok = out["state"] == "completed" and out["safety_state"] == "ok"
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
