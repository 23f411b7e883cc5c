"""Built reports kept in the store: a PDF is drawn once (seconds of matplotlib) and served
from then on, until something it was drawn from changes.

What a report is drawn from is summed up in a *fingerprint* (:func:`fingerprint`): the
session's record (state, end, frames, metrics, events and changes counted), its notes and
sign-off, the earlier sessions of the patient it is compared with, and the software version.
A session still running is never cached: it changes every second.

A PDF is drawn in a worker process of its own (at a lower CPU priority), never in the web
server's: seconds of matplotlib holding the server's GIL would hold up everything its event
loop does meanwhile, the e-stop's reply and the telemetry sockets included. (An in-memory
SQLite store, which another process cannot open, is drawn in-process.)
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from controller.errors import ExotutorError
from controller.runtime.orphan import SPAWN
from sessions.db import Database
from sessions.models import SafetyEvent, SessionReport, StepMetric, TherapySession
from sessions.outcomes import earlier_sessions
from sessions.repository import get_session, software_version
from sessions.state import TERMINAL_STATES

KINDS = ("clinical", "technical")

_locks: dict[tuple[int, str], threading.Lock] = {}
_locks_guard = threading.Lock()


def _writer(kind: str) -> Callable[[Session, int, io.BytesIO], int]:
    from sessions import clinical_report, reports

    if kind == "clinical":
        return clinical_report.write_pdf
    return reports.write_technical_pdf


_pool: ProcessPoolExecutor | None = None
_pool_guard = threading.Lock()
WORKER_NICE = 10


def shutdown_workers() -> None:
    """End the report workers (the server calls this when it stops)."""
    global _pool
    with _pool_guard:
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)


def _draw_in_worker(url: str, session_id: int, kind: str) -> tuple[bytes, int]:
    """In a report worker: open the store, draw the PDF, hand its bytes back."""
    from sessions.db import Database, make_engine

    database = Database.from_engine(make_engine(url))
    try:
        with database.session() as db:
            buffer = io.BytesIO()
            pages = _writer(kind)(db, session_id, buffer)
        return buffer.getvalue(), pages
    finally:
        database.close()


def _workers() -> ProcessPoolExecutor:
    global _pool
    with _pool_guard:
        if _pool is None:
            _pool = ProcessPoolExecutor(
                MAX_PARALLEL_BUILDS,
                mp_context=SPAWN,  # gone with the server even while starting (orphan.py)
                initializer=os.nice,  # a lower CPU priority than the server's
                initargs=(WORKER_NICE,),
            )
        return _pool


def _draw(database: Database, db: Session, session_id: int, kind: str) -> tuple[bytes, int]:
    url = database.url
    if url.get_backend_name() == "sqlite" and url.database in (None, "", ":memory:"):
        return _draw_here(db, session_id, kind, io.BytesIO())
    return (
        _workers()
        .submit(_draw_in_worker, url.render_as_string(hide_password=False), session_id, kind)
        .result()
    )


def _draw_here(db: Session, session_id: int, kind: str, buffer: io.BytesIO) -> tuple[bytes, int]:
    pages = _writer(kind)(db, session_id, buffer)
    return buffer.getvalue(), pages


def fingerprint(db: Session, session: TherapySession, kind: str) -> str:
    """A digest of everything the ``kind`` report of ``session`` is drawn from."""
    count_metrics = db.scalar(
        select(func.count()).select_from(StepMetric).where(StepMetric.session_id == session.id)
    )
    count_events = db.scalar(
        select(func.count()).select_from(SafetyEvent).where(SafetyEvent.session_id == session.id)
    )
    parts = {
        "kind": kind,
        "software": software_version(),
        "state": session.state,
        "ended_at": None if session.ended_at is None else session.ended_at.isoformat(),
        "frames": session.recorded_frames,
        "metrics": count_metrics,
        "events": count_events,
        "changes": len(session.parameter_changes),
        "params": session.controller_params,
        "kind_now": session.controller_kind,
        "therapist": session.therapist_id,
        "notes": session.notes,
        "signed": [
            session.signed_off_by,
            None if session.signed_off_at is None else session.signed_off_at.isoformat(),
        ],
        "earlier": [
            [
                s.id,
                s.state,
                s.recorded_frames,
                None if s.ended_at is None else s.ended_at.isoformat(),
            ]
            for s in earlier_sessions(db, session)
        ],
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True, slots=True)
class BuiltReport:
    """A report's bytes, and whether they came from the store or were drawn now (how long)."""

    data: bytes
    pages: int
    cached: bool
    build_s: float


MAX_PARALLEL_BUILDS = 2
"""PDFs drawn at once (each takes a core and tens of MiB for seconds): a bounded pool."""
BUILD_WAIT_S = 30.0
_builders = threading.BoundedSemaphore(MAX_PARALLEL_BUILDS)


class ReportsBusyError(ExotutorError):
    """Every report builder is busy for longer than a client should wait (HTTP 429)."""

    retry_after_s = 5


def report_pdf(database: Database, session_id: int, kind: str = "clinical") -> BuiltReport:
    """The ``kind`` PDF of a session: from the store when its fingerprint still matches,
    else drawn now (and kept, once the session has ended).

    Two requests for the same report at once draw it once: the second waits for the first.

    Raises:
        NotFoundError: no such session.
        ValueError: an unknown kind.
    """
    if kind not in KINDS:
        raise ValueError(f"report kind {kind!r}: allowed values are {', '.join(KINDS)}")
    with _locks_guard:
        lock = _locks.setdefault((session_id, kind), threading.Lock())
    with lock:
        with database.session() as db:
            session = get_session(db, session_id)
            final = session.state in {s.value for s in TERMINAL_STATES}
            digest = fingerprint(db, session, kind)
            row = db.scalar(
                select(SessionReport).where(
                    SessionReport.session_id == session_id, SessionReport.kind == kind
                )
            )
            if final and row is not None and row.fingerprint == digest:
                return BuiltReport(row.data, row.pages, True, row.build_s)
            if not _builders.acquire(timeout=BUILD_WAIT_S):
                raise ReportsBusyError(
                    f"{MAX_PARALLEL_BUILDS} reports are being drawn: try again in a few seconds"
                )
            try:
                started = time.perf_counter()
                data, pages = _draw(database, db, session_id, kind)
                build_s = time.perf_counter() - started
            finally:
                _builders.release()
        if final:
            _keep(database, session_id, kind, digest, data, pages, build_s)
        return BuiltReport(data, pages, False, build_s)


def _keep(
    database: Database,
    session_id: int,
    kind: str,
    digest: str,
    data: bytes,
    pages: int,
    build_s: float,
) -> None:
    try:
        with database.transaction() as db:
            db.execute(
                delete(SessionReport).where(
                    SessionReport.session_id == session_id, SessionReport.kind == kind
                )
            )
            db.add(
                SessionReport(
                    session_id=session_id,
                    kind=kind,
                    fingerprint=digest,
                    build_s=build_s,
                    pages=pages,
                    data=data,
                )
            )
    except IntegrityError:  # another process kept the same report meanwhile
        pass
