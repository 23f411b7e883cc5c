"""WebSocket clients for the backend tests: a real one, and one that never reads."""

from __future__ import annotations

import base64
import json
import os
import socket
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlparse

from websockets.sync.client import ClientConnection, connect


def telemetry_url(server: Any, session_id: int, token: str, **query: object) -> str:
    params = "&".join(f"{k}={v}" for k, v in {"token": token, **query}.items())
    return f"{server.ws_url}/ws/sessions/{session_id}/telemetry?{params}"


def open_socket(url: str) -> ClientConnection:
    return connect(url, open_timeout=30, max_size=2**24)


def frames_of(message: Any) -> list[dict[str, Any]]:
    """The telemetry frames in one message (single or batched); none for acks."""
    data = json.loads(message) if isinstance(message, str) else message
    if "frames" in data:
        return list(data["frames"])
    return [data] if "joints" in data else []


def collect(ws: ClientConnection, seconds: float) -> Iterator[dict[str, Any]]:
    """Every message received for ``seconds`` (decoded JSON)."""
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        try:
            message = ws.recv(timeout=left)
        except TimeoutError:
            return
        yield json.loads(message)


def request(
    ws: ClientConnection, message: dict[str, Any], timeout_s: float = 10.0
) -> dict[str, Any]:
    """Send a client message and return the server's answer (skipping telemetry frames)."""
    ws.send(json.dumps(message))
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        data = json.loads(ws.recv(timeout=left))
        if data.get("type") in ("ack", "error"):
            return data
    raise TimeoutError(f"no answer to {message}")


class StalledClient:
    """A client that completes the WebSocket handshake and then never reads a byte.

    Its receive buffer is made small, so the server's socket buffers fill within a second
    and every further send of the server to it would block: the slow client of the issue.
    """

    def __init__(self, url: str) -> None:
        parts = urlparse(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect((parts.hostname, parts.port))
        key = base64.b64encode(os.urandom(16)).decode()
        path = parts.path + (f"?{parts.query}" if parts.query else "")
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: {parts.hostname}:{parts.port}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("the server closed the connection during the handshake")
            head += chunk
        if not head.startswith(b"HTTP/1.1 101"):
            raise ConnectionError(head.decode(errors="replace"))

    def close(self) -> None:
        self.sock.close()
