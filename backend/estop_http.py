"""The e-stop's own HTTP door, served by the e-stop listener process, not by the web server.

A press sent to the web server's ``POST /api/estop`` is read by its event loop, which under a
flood of other requests (logins, live changes, downloads) has a queue of ready work, and
whose process shares two cores with everything else: a press waited 150–400 ms there. This
door is served by threads of the listener process (``SCHED_FIFO`` where allowed), on a port
of its own, so a press is read, checked and set in the words without the web server taking
any part: the reply names each loop's acknowledged tick, as the web server's does. The
server is told afterwards (an ``event``), and makes the latch durable and audits the press.

``POST /api/estop/direct`` (``/api/estop`` too, for scripts): the caller's login token,
either as ``Authorization: Bearer …`` or as the body (``token=…`` form-encoded, or the bare
token as ``text/plain``). A body-borne token keeps the browser's request *simple* in the
CORS sense: no preflight, one round trip from a page on the server's own port. CORS allows
any origin: the door takes no cookies, so a page elsewhere can press only with a token it
was given (and any holder of a token may press the e-stop through the server anyway).

A press is never refused for anything but a missing or forged token: not for a revoked one
(a stop is never the unsafe act), not for a role.
"""

from __future__ import annotations

import json
import ssl
import threading
import time
import urllib.parse
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

DIRECT_PATH = "/api/estop/direct"
PATHS = (DIRECT_PATH, "/api/estop")
BODY_MAX = 8192
READ_TIMEOUT_S = 5.0
"""A client that sends its request this slowly holds only its own thread, then is dropped."""


def token_user(secret: str, algorithm: str, token: str) -> str | None:
    """The user name a correctly signed, unexpired token names; None otherwise."""
    import jwt

    try:
        claims = jwt.decode(token, secret, algorithms=[algorithm], options={"require": ["exp"]})
        return str(claims["sub"])
    except (jwt.PyJWTError, KeyError, TypeError, ValueError):
        return None


def body_token(content_type: str, body: bytes) -> str:
    """The token a browser's simple request carries in its body ('' if none)."""
    text = body.decode("latin-1").strip()
    if content_type.startswith("application/x-www-form-urlencoded") or text.startswith("token="):
        return (urllib.parse.parse_qs(text).get("token") or [""])[0].strip()
    return text


class EStopDoor:
    """The door: a threaded HTTP(S) server whose every accepted press calls ``press``.

    Args:
        press: sets every word and returns the reply (the listener's press, with the
            acknowledgements it waited for); called with the user name and the arrival time.
        secret: the server's token signing key; algorithm: its JWT algorithm.
        host: where to listen (the web server's own host); port: 0 picks a free one.
        tls_cert, tls_key: the web server's certificate and key (HTTPS), or None.
    """

    def __init__(
        self,
        press: Callable[[str, int], dict[str, Any]],
        *,
        secret: str,
        algorithm: str,
        host: str,
        port: int = 0,
        tls_cert: Path | None = None,
        tls_key: Path | None = None,
    ) -> None:
        door = self

        class Handler(BaseHTTPRequestHandler):
            timeout = READ_TIMEOUT_S
            protocol_version = "HTTP/1.1"
            server_version = "exotutor-estop"

            def setup(self) -> None:
                super().setup()
                if isinstance(self.request, ssl.SSLSocket):  # here, not in the accepting thread
                    self.request.do_handshake()

            def log_message(self, format: str, *args: Any) -> None:
                pass  # the server audits presses; nothing is printed per request

            def do_OPTIONS(self) -> None:
                self._answer(204, None)

            def do_POST(self) -> None:
                received_ns = time.monotonic_ns()
                if self.path.split("?", 1)[0] not in PATHS:
                    self._answer(404, {"detail": f"not found: POST {DIRECT_PATH}"})
                    return
                length = int(self.headers.get("Content-Length") or 0)
                if length > BODY_MAX:
                    self._answer(413, {"detail": f"body: at most {BODY_MAX} bytes"})
                    return
                body = self.rfile.read(length) if length > 0 else b""
                scheme, _, token = (self.headers.get("Authorization") or "").partition(" ")
                if scheme.lower() != "bearer" or not token.strip():
                    token = body_token(self.headers.get("Content-Type") or "", body)
                user = token_user(secret, algorithm, token.strip()) if token.strip() else None
                if user is None:
                    self._answer(401, {"detail": "token: missing, forged or expired"})
                    return
                self._answer(200, door.press(user, received_ns))

            def _answer(self, status: int, reply: dict[str, Any] | None) -> None:
                data = json.dumps(reply).encode() if reply is not None else b""
                self.send_response(status)
                self.send_header("Access-Control-Allow-Origin", "*")
                self.send_header("Access-Control-Allow-Methods", "POST, OPTIONS")
                self.send_header("Access-Control-Allow-Headers", "Authorization, Content-Type")
                self.send_header("Access-Control-Max-Age", "7200")
                self.send_header("Cache-Control", "no-store")
                if reply is not None:
                    self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.press = press
        self.server = ThreadingHTTPServer((host, port), Handler)
        self.server.daemon_threads = True
        if tls_cert is not None and tls_key is not None:
            context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            context.load_cert_chain(str(tls_cert), str(tls_key))
            self.server.socket = context.wrap_socket(
                self.server.socket, server_side=True, do_handshake_on_connect=False
            )
        self.port = int(self.server.server_address[1])
        self._thread = threading.Thread(
            target=self.server.serve_forever, name="estop-door", daemon=True
        )

    def start(self) -> EStopDoor:
        self._thread.start()
        return self

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
