"""The 3D view behind the dashboard's login.

viser serves its own client and WebSocket on a port of its own, with no notion of users. Here
it binds to loopback only and the server puts it behind the same login as everything else:

* ``GET /api/viewer`` (bearer token) sets a short-lived, HTTP-only, same-site cookie scoped
  to ``/viewer`` and answers the iframe's URL on the server's own origin;
* ``GET /viewer/`` serves viser's bundled client page to a holder of that cookie;
* ``/viewer/ws`` relays the client's WebSocket to viser's, for a holder of that cookie.

The cookie is a token of its own (``purpose: viewer``) carrying the user's token version, so
a logout or a disable ends the view too.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from importlib import resources
from typing import Any

import jwt
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from backend.security import ALGORITHM, Principal

router = APIRouter()
COOKIE = "exotutor_viewer"
COOKIE_TTL_S = 8 * 3600
PURPOSE = "viewer"


def viewer_cookie(secret: str, principal: Principal, ttl_s: float = COOKIE_TTL_S) -> str:
    now = int(time.time())
    claims = {
        "uid": principal.user_id,
        "ver": principal.token_version,
        "purpose": PURPOSE,
        "iat": now,
        "exp": now + int(ttl_s),
    }
    return jwt.encode(claims, secret, algorithm=ALGORITHM)


def _holder(app: Any, cookie: str | None) -> bool:
    """Whether ``cookie`` is a valid, unrevoked viewer cookie (cached account state only)."""
    if not cookie:
        return False
    try:
        claims = jwt.decode(cookie, app.state.secret_key, algorithms=[ALGORITHM])
    except jwt.PyJWTError:
        return False
    if claims.get("purpose") != PURPOSE:
        return False
    state = app.state.accounts.cached(int(claims.get("uid", -1)))
    return state is not None and not state.disabled and state.token_version == int(claims["ver"])


def _client_page() -> str:
    return resources.files("viser").joinpath("client", "build", "index.html").read_text("utf-8")


@router.get("/viewer/", include_in_schema=False)
def viewer_page(request: Request) -> HTMLResponse:
    if not _holder(request.app, request.cookies.get(COOKIE)):
        raise HTTPException(401, "log in to the dashboard to see the 3D view")
    return HTMLResponse(_client_page(), headers={"Cache-Control": "no-store"})


@router.websocket("/viewer/ws")
async def viewer_socket(ws: WebSocket) -> None:
    view = getattr(ws.app.state, "viewer", None)
    if view is None or not _holder(ws.app, ws.cookies.get(COOKIE)):
        await ws.accept()  # then a close code the client can read (as the telemetry socket)
        await ws.close(code=4401, reason="log in to the dashboard to see the 3D view")
        return
    offered = list(ws.scope.get("subprotocols") or [])
    try:
        upstream = await connect(
            f"ws://127.0.0.1:{view.port}",
            subprotocols=offered or None,
            max_size=None,
            open_timeout=10,
        )
    except (OSError, TimeoutError):
        await ws.close(code=1011, reason="the 3D view is not running")
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except ConnectionClosed:
        pass
    finally:
        for task in tasks:
            task.cancel()
        await upstream.close()
        with contextlib.suppress(RuntimeError, ConnectionClosed):
            await ws.close(code=upstream.close_code or 1000)
