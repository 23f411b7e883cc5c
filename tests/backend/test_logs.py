"""Login tokens never reach the server's log (the socket's token is in its query string)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from backend.logs import RedactTokens, redact
from tests.backend.conftest import (
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import open_socket, request, telemetry_url


def test_redact_keeps_everything_but_the_token() -> None:
    assert redact('"WebSocket /ws/sessions/3/telemetry?token=eyJ.a-b_c&rate_hz=50"') == (
        '"WebSocket /ws/sessions/3/telemetry?token=***&rate_hz=50"'
    )
    record = logging.LogRecord(
        "uvicorn.error",
        logging.INFO,
        "",
        0,
        '%s - "WebSocket %s"',
        ("127.0.0.1:5", "/ws/x?token=secret"),
        None,
    )
    assert RedactTokens().filter(record)
    assert record.getMessage() == '127.0.0.1:5 - "WebSocket /ws/x?token=***"'


def test_the_server_log_holds_no_token(tmp_path_factory: pytest.TempPathFactory) -> None:
    server = start_server(
        Path(tmp_path_factory.mktemp("logs")), {"EXOTUTOR_VISER_ENABLED": "false"}, "info"
    )
    try:
        server.add_user("log-thera", "therapist")
        api = server.client("log-thera")
        sid = new_session(api, new_patient(api), duration_s=30.0)["id"]
        start_running(api, sid)
        token = server.token("log-thera")
        with open_socket(telemetry_url(server, sid, token)) as ws:
            assert request(ws, {"type": "heartbeat"})["type"] == "ack"
        api.post(f"/api/sessions/{sid}/stop")
    finally:
        stop_server(server)
    log = server.log()
    assert "WebSocket /ws/sessions" in log and "token=***" in log  # the socket was logged ...
    assert token not in log  # ... without its token
