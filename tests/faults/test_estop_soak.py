"""The e-stop soak: presses at random moments of a session's life, from REST, the socket and
the hardware button's datagram, each followed to the loop's torque.

Against a real server (its own processes, SQLite, the standby loop on, the e-stop listener and
its own HTTP door),
each press is made at one moment drawn from :data:`MOMENTS`: while a session is ``starting``
(the standby hand-over), running, paused, in the re-arm ramp after a Resume, during a burst of
live weight changes, during a controller replacement, right after a link-loss restore. Its
acknowledgement (the reply's, the socket ack's, or for the button ``GET /api/estop``'s)
names the tick from which the loop holds zero torque; the recorded frames from that tick
until the reset are checked to be exactly 0 N·m at every joint. A press whose torque is not
zero, or that is never acknowledged, is a lost press: there must be none.

Where Chromium is installed, a browser's page watches the main session as a second screen:
after every press on it the page's safety badge must read "estop" from the live stream, and
after every reset it must leave it (a badge that stays "ok" is a lost press on the screen).

The suite runs :data:`PRESSES` (30); ``make estop-soak`` runs 1000
(``EXOTUTOR_ESTOP_PRESSES=1000``).
"""

from __future__ import annotations

import json
import os
import queue
import random
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import ClientConnection, connect

from backend.devserver import PASSWORD, start_server, stop_server
from backend.estop_listener import SOCKET_NAME, press_button
from tests.faults.conftest import (
    LiveServer,
    add_users,
    new_patient,
    new_session,
    start_running,
    torque_rows,
    wait_state,
)

PRESSES = int(os.environ.get("EXOTUTOR_ESTOP_PRESSES", "30"))
MOMENTS = (
    "starting",
    "running",
    "paused",
    "ramp",
    "weights_burst",
    "controller_change",
    "link_restore",
)
CHANNELS = ("rest", "socket", "button", "direct")
"""The web server's REST route, the controlling screen's socket, the hardware button's
datagram, and the e-stop listener's own HTTP door (the dashboard's first choice)."""
ACK_TIMEOUT_S = 10.0
START_TIMEOUT_S = 180.0
"""A loop's start on a fresh install or a loaded machine (the server's own bound)."""
LINK_TIMEOUT_S = 0.5
BADGE_MS = 5_000
"""Gross bound for the watching page's badge to follow a press or a reset (a stall)."""


@pytest.fixture(scope="module")
def soak_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = start_server(
        Path(tmp_path_factory.mktemp("soak")),
        {"EXOTUTOR_STANDBY_LOOP": "true", "EXOTUTOR_VISER_ENABLED": "false"},
    )
    add_users(server)
    try:
        yield server
    finally:
        stop_server(server)


class _Watcher:
    """A browser's page open on a session as a second screen (observer), or nothing where
    Chromium is missing; ``follows`` waits for its badge and says whether it followed."""

    def __init__(self, server: LiveServer, sid: int) -> None:
        from tests.frontend.pages import CHROMIUM, CHROMIUM_ARGS, MISSING, log_in, sync_api, tid

        self.page: Any = None
        self.lagged: list[str] = []
        if MISSING is not None or os.environ.get("EXOTUTOR_SOAK_BROWSER", "1") == "0":
            return
        self._tid = tid
        self._playwright = sync_api.sync_playwright().start()
        self._browser = self._playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        context = self._browser.new_context(viewport={"width": 1280, "height": 800})
        context.route("**/viewer/**", lambda route: route.abort())  # WebGL in software: seconds
        self.page = context.new_page()
        log_in(self.page, server.base_url, "thera", PASSWORD)
        self.page.click(tid(f"live-session-{sid}"))
        self.badge = self.page.locator(tid("safety-state"))

    def follows(self, estop: bool, what: str) -> None:
        """Wait until the badge reads "estop" (``estop``) or anything else; a lag is kept."""
        if self.page is None:
            return
        from tests.frontend.pages import expect

        try:
            if estop:
                expect(self.badge).to_have_text("estop", timeout=BADGE_MS)
            else:
                expect(self.badge).not_to_have_text("estop", timeout=BADGE_MS)
        except AssertionError:
            shown = (self.badge.text_content() or "").strip()
            self.lagged.append(f"{what}: badge {shown!r} after {BADGE_MS} ms")

    def close(self) -> None:
        if self.page is not None:
            self._browser.close()
            self._playwright.stop()


class _Screen:
    """A controlling dashboard socket: drained by a thread of its own (so the server never
    waits on it), heartbeats while ``beating``, acks of its e-stops into a queue."""

    def __init__(self, server: LiveServer, sid: int) -> None:
        token = server.token("thera")
        url = f"{server.ws_url}/ws/sessions/{sid}/telemetry?token={token}&rate_hz=5&device=soak"
        self.ws: ClientConnection = connect(url, open_timeout=30, max_size=2**24)
        self.acks: queue.Queue[dict[str, Any]] = queue.Queue()
        self.beating = threading.Event()
        self.beating.set()
        self.closed = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        next_beat = 0.0
        while not self.closed.is_set():
            if self.beating.is_set() and time.monotonic() >= next_beat:
                self.ws.send('{"type": "heartbeat"}')
                next_beat = time.monotonic() + 0.2
            try:
                message = self.ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            except Exception:  # closed
                return
            data = json.loads(message)
            if data.get("type") in ("ack", "error") and data.get("of") == "estop":
                self.acks.put(data)

    def press(self) -> dict[str, Any]:
        self.ws.send('{"type": "estop"}')
        return self.acks.get(timeout=ACK_TIMEOUT_S)

    def close(self) -> None:
        self.closed.set()
        self.thread.join(5.0)
        self.ws.close()


@dataclass
class _Episode:
    sid: int
    moment: str
    channel: str
    from_tick: int
    to_tick: int | None = None
    """Last tick the e-stop surely held (the loop's tick just before its reset; None: to the
    session's end)."""


def _acknowledged_tick(api: httpx.Client, sid: int, generation: int) -> int:
    """The tick from which the loop acted on ``generation`` (GET /api/estop); a loop still
    starting acknowledges at its first tick (a fresh spawn on a loaded machine: seconds)."""
    deadline = time.monotonic() + ACK_TIMEOUT_S
    starting_until = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < max(deadline, starting_until):
        acked = api.get("/api/estop").json()["acknowledged"].get(str(sid))
        if acked is not None and acked["generation"] >= generation:
            assert acked["estop"] is True, acked
            return int(acked["tick"])
        if acked is None and api.get(f"/api/sessions/{sid}").json()["state"] == "starting":
            time.sleep(0.05)
            continue
        if time.monotonic() > deadline:
            break
        time.sleep(0.005)
    raise AssertionError(f"session {sid}: generation {generation} never acknowledged")


def _press(
    api: httpx.Client, server: LiveServer, screen: _Screen | None, channel: str, sid: int
) -> int:
    """Press through ``channel``; the tick from which ``sid``'s loop is at zero torque."""
    if channel == "button":
        path = Path(server.env["EXOTUTOR_DATA_DIR"]) / SOCKET_NAME
        answer = press_button(path, "soak")
        assert answer["ok"], answer
        reply = answer
    elif channel == "socket" and screen is not None:
        reply = screen.press()
        assert reply["type"] == "ack", reply
    elif channel == "direct":
        door = api.get("/api/estop").json()["direct_url"]
        assert door, "the e-stop listener's door is not named"
        token = str(api.headers["Authorization"]).split(" ", 1)[1]
        r = httpx.post(door, content=token, headers={"Content-Type": "text/plain"}, timeout=10)
        assert r.status_code == 200, r.text
        reply = r.json()
        assert reply["via"] == "direct", reply
    else:
        r = api.post("/api/estop")
        assert r.status_code == 200, r.text
        reply = r.json()
    assert str(sid) in reply["generations"], reply
    tick = reply.get("ticks", {}).get(str(sid))
    if isinstance(tick, int):
        acked = reply["acknowledged"][str(sid)]
        assert acked["estop"] is True and acked["tick"] == tick, acked
        return tick
    # the button's answer, a loop still starting, or one later than the reply's wait
    return _acknowledged_tick(api, sid, int(reply["generations"][str(sid)]))


def _until_the_server_holds_it(api: httpx.Client) -> None:
    """A press at the button or the door reaches the server from the listener: the reset is
    the therapist's next act once her screen shows the latch."""
    deadline = time.monotonic() + ACK_TIMEOUT_S
    while not api.get("/api/estop").json()["latched"]:
        assert time.monotonic() < deadline, "the server never learnt of the press"
        time.sleep(0.01)


def _reset(api: httpx.Client, sid: int | None) -> int | None:
    """Reset the e-stop; the loop's tick just before it (the e-stop surely held until then)."""
    tick = None
    if sid is not None:
        live = api.get(f"/api/sessions/{sid}").json()["live"]
        tick = int(live["tick"]) if live else None
    r = api.post("/api/estop/reset")
    assert r.status_code == 200, r.text
    return tick


def _burst(client: httpx.Client, sid: int, path: str, bodies: list[dict[str, Any]]) -> Any:
    def run() -> None:
        for body in bodies:
            client.patch(f"/api/sessions/{sid}/{path}", json=body)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _lose_and_restore(api: httpx.Client, screen: _Screen, sid: int) -> None:
    """The controlling screen goes silent past the timeout (link lost), then beats again."""

    def link() -> str:
        return str(api.get(f"/api/sessions/{sid}").json()["live"]["link_loss"])

    screen.beating.clear()
    deadline = time.monotonic() + 10.0
    while link() != "lost":
        assert time.monotonic() < deadline, "the link was never lost"
        time.sleep(0.05)
    screen.beating.set()
    while link() != "ok":
        assert time.monotonic() < deadline + 10.0, "the link never came back"
        time.sleep(0.01)


def test_every_press_at_any_moment_reaches_the_torque(soak_server: LiveServer) -> None:
    server = soak_server
    rng = random.Random(20261223)
    plan = [
        (MOMENTS[i % len(MOMENTS)], CHANNELS[(i // len(MOMENTS) + i) % len(CHANNELS)])
        for i in range(PRESSES)
    ]
    rng.shuffle(plan)
    api = server.client("thera")
    resa = server.client("resa")
    patient = new_patient(api)
    link = {"policy": "ramp", "timeout_s": LINK_TIMEOUT_S, "ramp_s": 0.5}
    main = int(new_session(api, patient, duration_s=3600.0, link_loss=link)["id"])
    start_running(api, main)
    screen = _Screen(server, main)
    watcher = _Watcher(server, main)
    episodes: list[_Episode] = []
    sessions = [main]
    try:
        for moment, channel in plan:
            if moment == "starting":
                sid = int(new_session(api, new_patient(api), duration_s=60.0)["id"])  # one live
                # session per patient: the second start is for another patient
                sessions.append(sid)
                assert api.post(f"/api/sessions/{sid}/start").status_code == 200
                time.sleep(rng.uniform(0.0, 0.4))
                ch = "rest" if channel == "socket" else channel  # no screen on it yet
                tick = _press(api, server, None, ch, sid)
                episodes.append(_Episode(sid, moment, ch, tick))
                wait_state(api, sid, {"running", "paused"}, START_TIMEOUT_S)
                _until_the_server_holds_it(api)
                _reset(api, None)
                watcher.follows(False, f"reset after press {len(episodes)} (starting)")
                assert api.post(f"/api/sessions/{sid}/stop").status_code == 200
                continue
            state = api.get(f"/api/sessions/{main}").json()["state"]
            thread = None
            if moment == "paused":
                if state == "running":
                    assert api.post(f"/api/sessions/{main}/pause").status_code == 200
                wait_state(api, main, {"paused"})
            else:
                if state == "paused":
                    assert api.post(f"/api/sessions/{main}/resume").status_code == 200
                    wait_state(api, main, {"running"})
                    if moment != "ramp":  # the ramp is the first moments after a Resume
                        time.sleep(0.6)
                if moment == "weights_burst":
                    bodies = [
                        {"alpha": 1.5e4 * (1 + 0.05 * (i % 4)), "beta": 1.0} for i in range(10)
                    ]
                    thread = _burst(api, main, "weights", bodies)
                elif moment == "controller_change":
                    thread = _burst(resa, main, "controller", [{"horizon": 12}, {"horizon": 10}])
                elif moment == "link_restore":
                    _lose_and_restore(api, screen, main)
            time.sleep(rng.uniform(0.0, 0.3))
            tick = _press(api, server, screen, channel, main)
            episodes.append(_Episode(main, moment, channel, tick))
            watcher.follows(True, f"press {len(episodes)} ({moment}, {channel})")
            if thread is not None:
                thread.join(30.0)
            time.sleep(rng.uniform(0.05, 0.2))
            _until_the_server_holds_it(api)
            episodes[-1].to_tick = _reset(api, main)
            watcher.follows(False, f"reset after press {len(episodes)}")
    finally:
        screen.close()
        watcher.close()
        for sid in sessions:
            api.post(f"/api/sessions/{sid}/stop")
        for sid in sessions:
            wait_state(api, sid, {"completed", "aborted", "interrupted"}, START_TIMEOUT_S)
    assert len(episodes) == PRESSES
    rows = {sid: torque_rows(api, sid) for sid in sessions}
    lost = []
    for e in episodes:
        held = [
            tau
            for t, tau in rows[e.sid]
            if t >= e.from_tick and (e.to_tick is None or t <= e.to_tick)
        ]
        if not held or max(held) != 0.0:
            lost.append((e, len(held), max(held, default=None)))
    assert not lost, f"{len(lost)} of {len(episodes)} presses not at zero torque: {lost[:5]}"
    assert not watcher.lagged, f"{len(watcher.lagged)} on the page: {watcher.lagged[:5]}"
