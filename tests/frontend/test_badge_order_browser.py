"""The safety badge is ordered by the loop's tick: an older message never brings "ok" back.

The badge hears from the stream's frames (``loop_tick``), the REST poll's ``live`` block
(``tick``) and the e-stop's reply (``acknowledged[id].tick``), over roads that do not keep
each other's order. The page's own :class:`LivePanel` (``frontend/js/live.js``) is fed, by
hand and in a fixed order, the messages that arrive late in a real run: a frame of an older
status once its hold is over, a poll reply sent before the stop and answered after a newer
one while the stream is quiet, a poll and a frame read before the tick at which the loop
acknowledged the press, a backlog of frames behind a newer poll that says "estop" (a stop
from the hardware button while the stream lags). Each must leave "estop"; a newer "ok" (after a reset) must still be
shown, so the panel is not simply frozen. Taken in arrival order (the dashboard before the
tick ordering), each of the late messages put "ok" back on the badge.

A second test checks the server's half on a running session: every frame names the loop tick
of the status it carries, never decreasing, the same counter as ``live.tick`` of the poll.
"""

from __future__ import annotations

from typing import Any

from tests.frontend.pages import api_get, create_patient, create_session, expect, log_in, tid


def test_an_older_message_never_brings_ok_back(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    # the vocabulary (safety states by severity) comes with /api/presets
    expect(page.locator(f"{tid('session-preset')} option").first).to_be_attached()
    seen = page.evaluate(
        """async () => {
            const { LivePanel } = await import("/js/live.js");
            const root = document.querySelector('[data-testid="live-panel"]').cloneNode(true);
            document.body.append(root);
            const panel = new LivePanel(root);
            const frame = (loopTick, state) => ({
                t: loopTick * 0.005, tick: loopTick % 200, loop_tick: loopTick, step: 1,
                phase_pct: 50, run_state: state === "ok" ? "running" : "paused",
                safety: {state, events: [], event_details: [], notices: []},
                assistance_scale: state === "ok" ? 1 : 0, joints: {},
            });
            const poll = (tick, state) => ({safety_state: state, tick, run_state: "paused",
                                            assistance_scale: 0, misses: 0});
            const badge = () => panel.badgeState;
            const out = {};

            panel.onFrame(frame(1000, "ok"));
            panel.onFrame(frame(1010, "estop"));
            panel.held.until = 0;                      // its hold (HOLD_MS) is over
            panel.onFrame(frame(1005, "ok"));          // a frame of an older status
            out.older_frame = badge();

            panel.lastFrameAt = performance.now() - 10_000;   // the stream went quiet
            panel.setFallback(poll(1020, "estop"));
            panel.render();
            panel.setFallback(poll(990, "ok"));        // sent before the stop, answered after
            panel.render();
            out.overtaken_poll = [badge(), panel.badge.classList.contains("badge-stale")];

            panel.reset();                             // another session: its own ticks
            panel.onFrame(frame(2000, "ok"));
            panel.noteEstop({tick: 2004, estop: true, generation: 3});  // the e-stop's reply
            out.reply = badge();
            panel.held.until = 0;
            panel.onFrame(frame(2003, "ok"));          // read before the acknowledging tick
            out.frame_before_ack = badge();
            panel.lastFrameAt = performance.now() - 10_000;
            panel.setFallback(poll(2004, "ok"));       // the status of the acknowledging tick
            panel.render();
            out.poll_before_ack = badge();

            panel.held.until = 0;
            panel.onFrame(frame(2400, "ok"));          // after a reset: newer, shown
            out.newer_ok = badge();
            panel.noteEstop({tick: 2004, estop: true, generation: 3});  // that reply, late
            out.late_reply = badge();

            // the stream alive but behind a backlog of frames, a stop from elsewhere (the
            // hardware button): the poll's newer status sets the badge, the backlog cannot undo it
            panel.setFallback(poll(2600, "estop"));
            out.newer_poll = [badge(), panel.badge.classList.contains("badge-stale")];
            panel.held.until = 0;
            for (let tick = 2410; tick < 2600; tick += 10) panel.onFrame(frame(tick, "ok"));
            out.backlog = badge();
            root.remove();
            return out;
        }"""
    )
    assert seen["older_frame"] == "estop", seen
    assert seen["overtaken_poll"] == ["estop", True], seen  # greyed: the stream is quiet
    assert seen["reply"] == "estop", seen
    assert seen["frame_before_ack"] == "estop", seen
    assert seen["poll_before_ack"] == "estop", seen
    assert seen["newer_ok"] == "ok", seen
    assert seen["late_reply"] == "ok", seen
    assert seen["newer_poll"] == ["estop", False], seen
    assert seen["backlog"] == "estop", seen


def test_frames_name_the_loop_tick_of_their_status(
    live_server: Any, page: Any, therapist: tuple[str, str]
) -> None:
    log_in(page, live_server.base_url, *therapist)
    create_patient(page, "BADGE-ORDER")
    session_id = create_session(page, "fixed", duration_s=600.0)
    page.click(tid("session-start"))
    expect(page.locator(tid("session-state"))).to_have_text("running")
    try:
        ticks = page.evaluate(
            """async (id) => {
                const token = sessionStorage.getItem("exotutor.token");
                const { telemetryUrl } = await import("/js/telemetry.js");
                const ws = new WebSocket(telemetryUrl(id, token, {control: false}));
                const got = [];
                await new Promise((done) => {
                    ws.onmessage = (e) => {
                        const m = JSON.parse(e.data);
                        for (const f of m.frames ?? [m]) if (!f.type) got.push(f.loop_tick);
                        if (got.length >= 20) { ws.close(); done(); }
                    };
                    setTimeout(done, 10_000);
                });
                return got;
            }""",
            session_id,
        )
        live = api_get(page, f"/sessions/{session_id}")["body"]["live"]
    finally:
        page.click(tid("session-stop"))
    assert len(ticks) >= 20, ticks
    assert all(isinstance(t, int) and t > 0 for t in ticks), ticks
    assert ticks == sorted(ticks), ticks
    assert live["tick"] >= ticks[-1], (live, ticks)  # the poll's counter, read later
