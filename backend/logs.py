"""The server's log configuration: uvicorn's, with login tokens kept out of the log.

Browsers cannot set headers on a WebSocket, so the dashboard's token travels in the query
string (``?token=…``), and uvicorn logs each socket's path with its query. A token in a log
file is a key anyone reading the log could use until it expires: :class:`RedactTokens`
replaces it with ``***`` in every record of uvicorn's handlers.
"""

from __future__ import annotations

import copy
import logging
import re
from typing import Any

from uvicorn.config import LOGGING_CONFIG

TOKEN_IN_QUERY = re.compile(r"(token=)[^&\s\"']+")


def redact(text: str) -> str:
    """``text`` with every ``token=…`` query value replaced by ``***``."""
    return TOKEN_IN_QUERY.sub(r"\1***", text)


class RedactTokens(logging.Filter):
    """Rewrites a record's message (and its arguments) without any token in it."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            args = record.args if isinstance(record.args, tuple) else (record.args,)
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in args)
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def log_config() -> dict[str, Any]:
    """uvicorn's logging configuration with :class:`RedactTokens` on each of its handlers."""
    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_tokens"] = {"()": RedactTokens}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact_tokens")
    return config
