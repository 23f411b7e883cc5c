"""What every response and request goes through before a handler: a body size cap (checked
before anything is read or parsed) and the browser security headers.

Both are plain ASGI, so a 413 costs no parsing and no thread, and the WebSocket routes pass
through untouched.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


class BodyLimit:
    """413 for a request body over ``max_bytes``: by its Content-Length before it is read,
    or while it streams in (chunked uploads)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None:
            try:
                too_big = int(length) > self.max_bytes
            except ValueError:
                too_big = True
            if too_big:
                await _send_413(send, self.max_bytes)
                return
        seen = 0
        refused = False
        started = False

        async def limited_receive() -> Message:
            nonlocal seen, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # answer now; the app sees a client that went away (its own error
                    # handling of a broken body would say 400)
                    refused = True
                    if not started:
                        await _send_413(send, self.max_bytes)
                    return {"type": "http.disconnect"}
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 has been sent
            started = started or message["type"] == "http.response.start"
            await send(message)

        await self.app(scope, limited_receive, tracking_send)


async def _send_413(send: Send, max_bytes: int) -> None:
    body = (
        b'{"detail": "request body: larger than the allowed '
        + str(max_bytes).encode()
        + b' bytes"}'
    )
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [(b"content-type", b"application/json"), (b"connection", b"close")],
        }
    )
    await send({"type": "http.response.body", "body": body})


NO_STORE_PREFIXES = ("/api/",)
"""Reports, exports and every other API answer: never kept in a shared cache or on disk."""
OWN_SCRIPT_PATHS = ("/docs", "/redoc", "/openapi.json", "/viewer/")
"""Pages that bring their own inline script (the API docs, viser's bundled client): they
get the framing and sniffing headers, not the dashboard's CSP."""

HSTS_MAX_AGE_S = 365 * 24 * 3600
HSTS_VALUE = f"max-age={HSTS_MAX_AGE_S}".encode()


class SecurityHeaders:
    """The dashboard's security headers: a CSP without inline script, no framing by other
    sites, no MIME sniffing, no referrer; ``no-store`` on the API; HSTS on every answer that
    went out over TLS (the server's own, or a trusted proxy's ``X-Forwarded-Proto: https``).

    Args:
        frame_src: origins the dashboard may frame (the 3D view's own port).
        hsts: send ``Strict-Transport-Security`` over TLS (browsers then never try plain
            HTTP to this name again, for :data:`HSTS_MAX_AGE_S`).
    """

    def __init__(
        self,
        app: ASGIApp,
        frame_src: str = "",
        hsts: bool = False,
        door_port: Callable[[], int | None] | None = None,
    ) -> None:
        self.app = app
        self.hsts = hsts
        self.frame_src = frame_src
        self.door_port = door_port
        self.csp = self._csp("")
        self._csps: dict[str, bytes] = {}

    def _csp(self, door: str) -> bytes:
        """The policy; ``door``: the e-stop listener's door the page may also post to."""
        csp = (
            "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
            f"img-src 'self' data: blob:; connect-src 'self' ws: wss: {door}".rstrip()
            + f"; frame-src 'self' {self.frame_src}".rstrip()
            + "; frame-ancestors 'self'; base-uri 'none'; form-action 'self'; object-src 'none'"
        )
        return csp.encode()

    def _policy(self, scope: Scope) -> bytes:
        """The policy for this request: with the e-stop door's origin on the host it reached
        (the door listens on a port of its own, see :mod:`backend.estop_http`)."""
        port = self.door_port() if self.door_port is not None else None
        if not port:
            return self.csp
        host = b""
        for name, value in scope.get("headers", ()):
            if name == b"host":
                host = value
                break
        hostname = host.decode("latin-1").rsplit(":", 1)[0] if host else "127.0.0.1"
        if host.startswith(b"["):
            hostname = host.decode("latin-1").split("]", 1)[0] + "]"
        door = f"{scope.get('scheme', 'http')}://{hostname}:{port}"
        if door not in self._csps and len(self._csps) < 64:
            self._csps[door] = self._csp(door)
        return self._csps.get(door) or self._csp(door)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                names = {k.lower() for k, _ in headers}
                extra = [
                    (b"x-content-type-options", b"nosniff"),
                    (b"referrer-policy", b"no-referrer"),
                    (b"x-frame-options", b"SAMEORIGIN"),
                ]
                if not path.startswith(OWN_SCRIPT_PATHS):
                    extra.append((b"content-security-policy", self._policy(scope)))
                if self.hsts and scope.get("scheme") == "https":
                    extra.append((b"strict-transport-security", HSTS_VALUE))
                if path.startswith(NO_STORE_PREFIXES):
                    extra.append((b"cache-control", b"no-store"))
                headers += [(k, v) for k, v in extra if k not in names]
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, with_headers)
