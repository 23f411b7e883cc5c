"""The live telemetry socket: ``/ws/sessions/{id}/telemetry?token=…``.

Each connection has its own cursor on the loop's shared memory and two tasks: a *sender*
that wakes at the client's message rate, reads what is new, keeps the frames on the
client's time grid (``rate_hz``, default 50, up to the loop rate) and queues them (one
frame per message, or ``{"frames": [...]}`` when more than one is due), a *receiver* for the
client's messages, and a *writer* that sends what both queue through the socket's
:class:`~backend.outbox.Outbox`: a frame that changes the safety state, and the e-stop's
answer, go ahead of everything queued (the badge turns "estop" from the first frame that
says so), routine frames beyond a few are dropped oldest first. A client that stops reading
blocks its own writer only, and its sender reads only the newest frames (at most
``MAX_BATCH``), so nothing queues without bound and no other client, nor the loop, ever
waits for it.

Client messages (JSON): ``{"type": "heartbeat"}``, ``{"type": "set_weights", "alpha",
"beta"}``, ``{"type": "estop"}``, ``{"type": "take_control"}``; answered ``{"type": "ack",
...}`` or ``{"type": "error", "detail"}``. Any message counts as a heartbeat for the
link-loss policy, and is counted the moment it arrives: a command that waits on the loop
(weights) is answered from a task of its own, in order, while heartbeats keep being read;
the e-stop is pressed the moment it is read, on a task of its own, never behind a live change
(the listener process sets the words, :mod:`backend.estop_listener`).

Control (``?control=true``, the default, with ``?device=…`` naming the screen): see
:mod:`backend.presence`. An observer (``control=false``, or a screen whose control another
took) gets ``{"type": "error"}`` for ``set_weights``; the e-stop works from every socket.
A screen that loses control is told ``{"type": "control", "controlling": false, "by": user}``.

Authentication: ``?ticket=…`` (single use, from ``POST /api/stream-tickets``: no bearer
token in the URL) or, for scripts, ``?token=…``. A browser's ``Origin`` must be the server's
own or one of ``EXOTUTOR_ALLOWED_ORIGINS``. The token is checked again about once a second:
a logout, a password change or a disabled account closes the socket with 4401.

Sites: a session of a patient of a site the caller is not in closes with 4404, as an unknown
one (:mod:`backend.scope`); opening a socket is recorded as a read of the patient's data.

Close codes: 4401 bad, missing or revoked token, 4403 foreign origin, 4404 unknown session,
4409 session not running, 4422 bad query parameter, 4429 too many sockets of this user.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from typing import Any

import msgpack
from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect

from backend.errors import ConflictError
from backend.estop import EStopPress, SentPress
from backend.frames import FrameContext, decimate, frame_json
from backend.manager import SessionManager
from backend.outbox import Lane, Outbox
from backend.runtime import SessionRuntime
from backend.scope import scope_of, visible_session
from backend.security import Principal, read_token
from controller.errors import ExotutorError
from sessions.errors import NotFoundError

LOG = logging.getLogger(__name__)
router = APIRouter()

DEFAULT_RATE_HZ = 50.0
MAX_BATCH = 20
"""Most frames in one message: a client that fell behind gets the newest ones."""
RECHECK_S = 1.0
"""How often an open socket re-checks its token (revocation)."""


def _query_float(ws: WebSocket, name: str, default: float, low: float, high: float) -> float:
    raw = ws.query_params.get(name)
    if raw is None:
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (low <= value <= high):
        raise ValueError(f"{name} = {raw!r}: allowed range is {low:g}-{high:g}")
    return value


class _Connection:
    def __init__(
        self,
        ws: WebSocket,
        manager: SessionManager,
        runtime: SessionRuntime,
        principal: Principal,
        rate_hz: float,
        batch: int,
        binary: bool,
    ) -> None:
        self.ws = ws
        self.manager = manager
        self.runtime = runtime
        self.principal = principal
        self.period_s = 1.0 / rate_hz
        self.batch = batch
        self.binary = binary
        self.reader = runtime.reader()
        self.send_lock = asyncio.Lock()
        exo = runtime.setup.exoskeleton
        self.context = FrameContext(present=exo.present_joints, active=exo.active_mask)
        self.event_seen = runtime.recent_events[-1][0] if runtime.recent_events else 0
        self.client_id: int | None = None
        self.told_demoted = False
        self.outbox = Outbox()
        self.sent_state: str | None = None
        """The safety state of the last frame queued (a change goes out on the urgent lane)."""
        self._presses: set[asyncio.Task[None]] = set()

    async def send(self, message: dict[str, Any]) -> None:
        """Write one message now (the outbox's writer; everything else posts)."""
        async with self.send_lock:
            if self.binary:
                await self.ws.send_bytes(msgpack.packb(message))
            else:
                await self.ws.send_text(json.dumps(message, allow_nan=False))

    def post(self, message: dict[str, Any], lane: Lane = "reply") -> None:
        """Queue one message for the writer (:mod:`backend.outbox`: urgent lane first)."""
        self.outbox.put(message, lane)

    async def run_writer(self) -> None:
        """Send what is posted, urgent first, until the socket fails."""
        await self.outbox.drain_into(self.send)

    async def flushed(self, timeout_s: float = 2.0) -> None:
        """Wait until everything posted has gone out (the end notice before the close)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while any(self.outbox.waiting(lane) for lane in ("urgent", "reply", "frames")):
            if loop.time() >= end:
                return
            await asyncio.sleep(0.01)

    def _refresh_context(self) -> None:
        rt, ctx = self.runtime, self.context
        status = rt.status()
        params = status.controller_params or {}
        ctx.alpha = float(params.get("alpha", 0.0) or 0.0)
        ctx.beta = float(params.get("beta", 0.0) or 0.0)
        ctx.cost = str(params.get("cost", "assist"))
        ctx.error_tolerance_rad = math.radians(float(params.get("error_tolerance_deg", 5.0) or 0.0))
        ctx.run_state = status.run_state
        ctx.safety_state = status.safety_state
        ctx.loop_tick = status.tick
        ctx.assistance_scale = status.assistance_scale
        ctx.k_user_est_nm_per_rad = rt.k_user_est_nm_per_rad
        ctx.events = [m for n, m in list(rt.recent_events) if n > self.event_seen]
        ctx.event_details = [d for n, d in list(rt.recent_details) if n > self.event_seen]
        ctx.notices = rt.notices.active()
        ctx.figures = rt.figures.snapshot(status.assistance_scale > 0.0)
        if rt.recent_events:
            self.event_seen = rt.recent_events[-1][0]

    def revoked(self) -> bool:
        """Whether this socket's token stopped being valid (memory only: no database)."""
        state = self.ws.app.state.accounts.cached(self.principal.user_id)
        return state is not None and (
            state.disabled or state.token_version != self.principal.token_version
        )

    async def run_sender(self) -> None:
        loop = asyncio.get_running_loop()
        wake_every = self.period_s * self.batch
        next_wake = loop.time()
        next_t = -math.inf
        next_check = loop.time() + RECHECK_S
        while True:
            if loop.time() >= next_check:
                next_check = loop.time() + RECHECK_S
                if self.revoked():
                    raise _RevokedError()
            if not self.told_demoted and self.client_id is not None:
                by = self.manager.presence.demoted_by(self.client_id)
                if by:
                    self.told_demoted = True
                    self.post({"type": "control", "controlling": False, "by": by})
            next_wake += wake_every
            delay = next_wake - loop.time()
            if delay < 0:  # we were held up (a slow client): start a fresh schedule
                next_wake = loop.time()
                delay = 0.0
            await asyncio.sleep(delay)
            rows = self.reader.read()
            if self.runtime.ended and len(rows) == 0:
                self.post(self.runtime.end_notice())
                await self.flushed()
                return
            if len(rows) == 0:
                continue
            picked, next_t = decimate(rows, next_t, self.period_s)
            if len(picked) == 0:
                continue
            picked = picked[-MAX_BATCH:]
            self._refresh_context()
            now = time.time()
            frames = [frame_json(row, self.context, now) for row in picked]
            self.context.events = []
            self.context.event_details = []
            # a frame that changes the safety state goes ahead of the routine ones queued
            changed = self.context.safety_state != self.sent_state
            self.sent_state = self.context.safety_state
            message = frames[0] if len(frames) == 1 else {"frames": frames}
            self.post(message, "urgent" if changed else "frames")

    async def run_receiver(self, client_id: int | None) -> None:
        self.client_id = client_id
        work: asyncio.Queue[str] = asyncio.Queue(maxsize=64)
        worker = asyncio.create_task(self._work(work))
        try:
            while True:
                text = await self.ws.receive_text()
                if client_id is not None:
                    self.manager.presence.seen(client_id)
                if '"heartbeat"' in text and text.replace(" ", "") == '{"type":"heartbeat"}':
                    self.post({"type": "ack", "of": "heartbeat"})
                    continue
                if worker.done():
                    worker.result()  # the socket's send failed: end the connection
                if _is_estop(text):  # sent now, never behind a live change in this queue
                    sent = self.manager.estop.send_press(self.principal.username)
                    press = asyncio.create_task(self._press(sent))
                    self._presses.add(press)
                    press.add_done_callback(self._presses.discard)
                    continue
                if work.full():
                    self.post({"type": "error", "detail": "too many requests in flight"})
                    continue
                work.put_nowait(text)
        finally:
            worker.cancel()

    async def _press(self, sent: SentPress) -> None:
        """The rest of an e-stop sent the moment it was read, answered on a task of its own."""
        self.post(_estop_ack(await self.manager.estop.press(self.principal, sent)), "urgent")
        self.manager.forward_press(self.principal.username)

    async def _work(self, work: asyncio.Queue[str]) -> None:
        """Answer the non-heartbeat messages one at a time, in the order they came."""
        while True:
            text = await work.get()
            answer = await self._answer(text)
            self.post(answer, "urgent" if answer.get("of") == "estop" else "reply")

    def controls(self) -> bool:
        return self.client_id is not None and self.manager.presence.controlling(self.client_id)

    async def _answer(self, text: str) -> dict[str, Any]:
        try:
            message = json.loads(text)
            kind = message.get("type") if isinstance(message, dict) else None
        except ValueError:
            return {"type": "error", "detail": "messages are JSON objects with a 'type'"}
        try:
            if kind == "heartbeat":
                return {"type": "ack", "of": "heartbeat"}
            if kind == "take_control":
                if self.client_id is None:
                    return {
                        "type": "error",
                        "detail": "this socket observes (control=false): reconnect with control=true",
                    }
                if not self.principal.may("therapist"):
                    return {
                        "type": "error",
                        "detail": f"role {self.principal.role!r} may not control",
                    }
                others = self.manager.presence.take_control(self.client_id, self.principal)
                return {"type": "ack", "of": "take_control", "controlling": True, "from": others}
            if kind == "estop":  # on the event loop: no thread pool, no database
                ack = _estop_ack(await self.manager.estop.press(self.principal))
                self.manager.forward_press(self.principal.username)
                return ack
            if kind == "set_weights":
                alpha, beta = message.get("alpha"), message.get("beta")
                for name, value in (("alpha", alpha), ("beta", beta)):
                    if isinstance(value, bool) or not isinstance(value, int | float):
                        return {"type": "error", "detail": f"{name}: a number is required"}
                if not self.principal.may("therapist"):
                    return {
                        "type": "error",
                        "detail": f"role {self.principal.role!r} may not set weights",
                    }
                if not self.controls():
                    return {
                        "type": "error",
                        "detail": "this screen observes the session: take control first",
                    }
                values = await asyncio.to_thread(
                    self.manager.changes.set_weights,
                    self.runtime.session_id,
                    float(alpha),
                    float(beta),
                    self.principal,
                )
                return {"type": "ack", "of": "set_weights", **values}
        except (ExotutorError, ValueError) as err:
            return {"type": "error", "detail": str(err)}
        return {
            "type": "error",
            "detail": f"type = {kind!r}: allowed values are heartbeat, set_weights, estop, "
            "take_control",
        }


def _estop_ack(pressed: EStopPress) -> dict[str, Any]:
    return {
        "type": "ack",
        "of": "estop",
        "latched": True,
        "ticks": pressed.ticks,
        "durable": pressed.durable,
        "acknowledged": pressed.acknowledged,
        "received_ns": pressed.received_ns,
        "set_ns": pressed.set_ns,
        "via": pressed.via,
        "generations": pressed.generations,
    }


def _is_estop(text: str) -> bool:
    """Whether a client's message is the e-stop (cheap test first: most are heartbeats)."""
    if '"estop"' not in text:
        return False
    try:
        message = json.loads(text)
    except ValueError:
        return False
    return isinstance(message, dict) and message.get("type") == "estop"


class _RevokedError(Exception):
    """The socket's token was revoked while it was open."""


def origin_allowed(ws: WebSocket, allowed: list[str]) -> bool:
    """No ``Origin`` (not a browser), the server's own, or one of ``allowed``."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True
    host = ws.headers.get("host", "")
    own = {f"http://{host}", f"https://{host}"}
    return origin in own or origin in allowed


def _visible(app: Any, principal: Principal, session_id: int) -> bool:
    """Whether the caller may see the session (:mod:`backend.scope`): one of another site's
    patients is closed with 4404, as an unknown one."""
    with app.state.database.session() as db:
        try:
            visible_session(db, scope_of(db, principal), session_id)
        except NotFoundError:
            return False
    return True


def _open_sockets(app: Any) -> dict[int, int]:
    counts: dict[int, int] | None = getattr(app.state, "open_sockets", None)
    if counts is None:
        counts = app.state.open_sockets = {}
    return counts


@router.websocket("/ws/sessions/{session_id}/telemetry")
async def telemetry(ws: WebSocket, session_id: int) -> None:
    """Live frames of a running session (see the module docstring for the protocol)."""
    await ws.accept()
    app = ws.app
    manager: SessionManager = app.state.manager
    if not origin_allowed(ws, list(manager.settings.allowed_origins)):
        await ws.close(code=4403, reason="this origin may not open the telemetry socket")
        return
    ticket = ws.query_params.get("ticket")
    token = app.state.tickets.redeem(ticket) if ticket else ws.query_params.get("token", "")
    try:
        if not token:
            raise HTTPException(401, "no valid ticket or token (tickets are single use, 30 s)")
        principal = read_token(app.state.secret_key, token)
        state = await asyncio.to_thread(app.state.accounts.state, principal.user_id)
        if state is None or state.disabled or state.token_version != principal.token_version:
            raise HTTPException(401, "this token was revoked or its account disabled")
    except HTTPException as err:
        await ws.close(code=4401, reason=str(err.detail)[:120])
        return
    sockets = _open_sockets(app)
    limit = manager.settings.max_sockets_per_user
    if sockets.get(principal.user_id, 0) >= limit:
        await ws.close(code=4429, reason=f"at most {limit} open sockets per user")
        return
    try:
        loop_rate = manager.settings.loop_rate_hz
        rate_hz = _query_float(ws, "rate_hz", DEFAULT_RATE_HZ, 1.0, loop_rate)
        batch = int(_query_float(ws, "batch", 1, 1, MAX_BATCH))
        fmt = ws.query_params.get("format", "json")
        if fmt not in ("json", "msgpack"):
            raise ValueError(f"format = {fmt!r}: allowed values are json, msgpack")
        control = ws.query_params.get("control", "true").lower() != "false"
        device = ws.query_params.get("device", "")
        take = ws.query_params.get("take_control", "false").lower() == "true"
        if len(device) > 64 or not all(c.isalnum() or c in "-_" for c in device):
            raise ValueError("device: at most 64 letters, digits, '-' or '_'")
    except ValueError as err:
        await ws.close(code=4422, reason=str(err)[:120])
        return
    if not await asyncio.to_thread(_visible, app, principal, session_id):
        await ws.close(code=4404, reason=f"session {session_id} does not exist")
        return
    runtime = manager.runtime(session_id)
    if runtime is None:
        try:
            owner = await asyncio.to_thread(manager.require_session, session_id)
        except ExotutorError:
            await ws.close(code=4404, reason=f"session {session_id} does not exist")
            return
        where = "is not running" if owner is None else f"runs on server {owner.name} {owner.url}"
        await ws.close(code=4409, reason=f"session {session_id} {where}"[:120])
        return
    app.state.read_log.read(principal.username, "telemetry socket", session_id)
    conn = _Connection(ws, manager, runtime, principal, rate_hz, batch, fmt == "msgpack")
    client_id = manager.presence.connect(session_id, principal, device) if control else None
    conn.client_id = client_id
    if client_id is not None and take and principal.may("therapist"):
        manager.presence.take_control(client_id, principal)
    sockets[principal.user_id] = sockets.get(principal.user_id, 0) + 1
    sender = asyncio.create_task(conn.run_sender())
    receiver = asyncio.create_task(conn.run_receiver(client_id))
    writer = asyncio.create_task(conn.run_writer())
    revoked = False
    try:
        done, _pending = await asyncio.wait(
            {sender, receiver, writer}, return_when=asyncio.FIRST_COMPLETED
        )
        for task in done:
            revoked |= isinstance(task.exception(), _RevokedError)
            if task.exception() is not None and not isinstance(
                task.exception(), WebSocketDisconnect | ConflictError | RuntimeError | _RevokedError
            ):
                LOG.error("telemetry socket of session %s: %r", session_id, task.exception())
    finally:
        sender.cancel()
        receiver.cancel()
        writer.cancel()
        sockets[principal.user_id] -= 1
        if client_id is not None:
            manager.presence.disconnect(client_id)
    if revoked:
        await ws.close(code=4401, reason="the token was revoked")
        return
    if sender.done() and not sender.cancelled() and sender.exception() is None:
        await ws.close(code=1000, reason="session ended")
