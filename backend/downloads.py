"""The files the API hands out as downloads: a report PDF from the cache, a text export.

Each is an attachment with a file name, so a browser saves it rather than showing it; a PDF
says in headers how it was obtained (pages, from the cache or built now, and how long the
build took), which the dashboard and the load tests read.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import IO

from fastapi import Response
from sqlalchemy.orm import Session

from sessions.db import Database
from sessions.report_cache import report_pdf
from sessions.repository import get_session


def pdf_response(database: Database, session_id: int, kind: str, filename: str) -> Response:
    """A report PDF from the cache (or built now), with how it was obtained in headers."""
    built = report_pdf(database, session_id, kind)
    return Response(
        built.data,
        media_type="application/pdf",
        headers={
            "Content-Disposition": f'attachment; filename="{filename}"',
            "X-Report-Pages": str(built.pages),
            "X-Report-Cached": "true" if built.cached else "false",
            "X-Report-Build-Seconds": f"{built.build_s:.2f}",
        },
    )


def text_response(
    write: Callable[[Session, int, IO[str]], object],
    db: Session,
    session_id: int,
    media: str,
    filename: str,
) -> Response:
    """What ``write`` writes of a session, whole (404 first for an unknown session)."""
    get_session(db, session_id)
    buffer = io.StringIO()
    write(db, session_id, buffer)
    return Response(
        buffer.getvalue(),
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )
