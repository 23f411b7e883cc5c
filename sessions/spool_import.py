"""At start-up, before dead sessions are marked: the uncommitted tail of each loop's spool.

A loop process writes every frame of its session to a spool of its own
(:mod:`controller.runtime.spool`), and the server's recorder commits the store's rows from it.
Whatever killed the server (SIGKILL, a power cut after the last sync, a store that was down when
the session ended), the spool holds the frames the store may lack: :func:`import_spools`
stores the rows past the last committed one, computes the metrics of the steps they complete,
marks a session that was still active ``interrupted`` with the exact span the spool holds
(first and last tick, first and last time), and only then deletes the spool.

A spool is left alone while its session's owner (another server on this host, or one whose
heartbeat is fresh) is alive; a spool of another store, or one whose session this store does
not know, is left on disk with a warning.
"""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, insert, select
from sqlalchemy.orm import Session

from controller.runtime.spool import SpoolError, SpoolHeader, SpoolReader, list_spools
from controller.runtime.telemetry import PACKED_COLUMNS
from sessions.db import Database
from sessions.models import StepMetric, TelemetryChunk, TherapySession, utcnow
from sessions.repository import STALE_AFTER_S, _pid_alive, mark_interrupted_span
from sessions.state import ACTIVE_STATES
from sessions.stepmetrics import metrics_from_packed
from sessions.telemetry import chunk_values, next_seq

log = logging.getLogger(__name__)

LOOP_EXIT_WAIT_S = 10.0
"""How long to wait for a killed server's loop process to notice and close its spool."""
CHUNK_FRAMES = 200
MAX_STEP_ROWS = 20_000
"""The longest step looked back for at the commit boundary (100 s at 200 Hz)."""
_STEP = PACKED_COLUMNS.index("step")


@dataclass(frozen=True, slots=True)
class SpoolImport:
    """What one spool gave the store.

    Attributes:
        session_id: its session.
        rows: rows the spool held; ``first_tick``/``last_tick`` the loop's ticks they span.
        imported: rows stored now (the tail past the last committed row).
        interrupted: the session was active and is now ``interrupted``.
        lost: frames the loop could not write to the spool (a full disk).
    """

    session_id: int
    rows: int
    first_tick: int
    last_tick: int
    imported: int
    interrupted: bool
    lost: int


def store_key(database: Database) -> str:
    """The store a spool belongs to, as its header names it (the URL without its password)."""
    return database.url.render_as_string(hide_password=True)


def _owner_alive(session: TherapySession) -> bool:
    """The same rule as :func:`sessions.repository.mark_interrupted`: a pid on this host, or
    a fresh heartbeat elsewhere."""
    if session.state not in {s.value for s in ACTIVE_STATES}:
        return False
    if session.owner_host == socket.gethostname() and session.owner_pid is not None:
        return _pid_alive(session.owner_pid)
    last_seen = session.heartbeat_at or session.started_at or session.created_at
    return last_seen >= utcnow() - timedelta(seconds=STALE_AFTER_S)


def _wait_for_loop(reader: SpoolReader, timeout_s: float) -> SpoolHeader:
    """The header once its loop process has closed it or is gone (bounded)."""
    deadline = time.monotonic() + timeout_s
    header = reader.header()
    while not header.closed and _pid_alive(reader.loop_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
        header = reader.header()
    return header


def import_spools(
    database: Database,
    directory: str | Path,
    *,
    loop_exit_wait_s: float = LOOP_EXIT_WAIT_S,
) -> list[SpoolImport]:
    """Store the uncommitted tail of every spool in ``directory``; delete each one stored.

    Runs before :func:`sessions.repository.mark_interrupted` (which then finds nothing left of
    these sessions to mark). A spool that cannot be read is left where it is (logged).

    Returns:
        One entry per spool imported.
    """
    done: list[SpoolImport] = []
    key = store_key(database)
    for path in list_spools(directory):
        try:
            with SpoolReader(path) as reader:
                result = _import_one(database, reader, key, loop_exit_wait_s)
        except (SpoolError, OSError) as err:
            log.error("spool %s not imported: %s", path, err)
            continue
        if result is None:
            continue
        done.append(result)
        path.unlink(missing_ok=True)
        log.warning(
            "session %s: %d frames imported from its spool (ticks %d-%d)%s",
            result.session_id,
            result.imported,
            result.first_tick,
            result.last_tick,
            "; marked interrupted" if result.interrupted else "",
        )
    return done


def _import_one(
    database: Database, reader: SpoolReader, key: str, wait_s: float
) -> SpoolImport | None:
    sid = reader.session_id
    if reader.meta.get("store", key) != key:
        log.warning(
            "spool %s belongs to another store (%s): left alone",
            reader.path,
            reader.meta.get("store"),
        )
        return None
    with database.session() as db:
        session = db.get(TherapySession, sid)
        if session is None:
            log.warning("spool %s: this store has no session %d: left alone", reader.path, sid)
            return None
        if _owner_alive(session):
            return None  # a live server records it
    header = _wait_for_loop(reader, wait_s)
    with database.transaction() as db:
        session = db.get(TherapySession, sid)
        if session is None:
            return None
        committed = int(
            db.scalar(
                select(func.coalesce(func.sum(TelemetryChunk.frames), 0)).where(
                    TelemetryChunk.session_id == sid
                )
            )
            or 0
        )
        imported = max(0, header.rows - committed)
        if imported:
            _store_tail(db, reader, sid, committed, header.rows)
        first_t, last_t = _span_times(reader, header)
        session.recorded_frames = (session.recorded_frames or 0) + imported
        session.dropped_frames = max(session.dropped_frames or 0, header.lost)
        db.flush()
        interrupted = mark_interrupted_span(
            db,
            sid,
            first_tick=header.first_tick,
            last_tick=header.last_tick,
            first_t_s=first_t,
            last_t_s=last_t,
            frames=header.rows,
            imported=imported,
        )
    return SpoolImport(
        session_id=sid,
        rows=header.rows,
        first_tick=header.first_tick,
        last_tick=header.last_tick,
        imported=imported,
        interrupted=interrupted,
        lost=header.lost,
    )


def _span_times(reader: SpoolReader, header: SpoolHeader) -> tuple[float, float]:
    if header.rows == 0:
        return float("nan"), float("nan")
    return float(reader.read(0, 1)[0, 0]), float(reader.read(header.rows - 1, header.rows)[0, 0])


def _store_tail(db: Session, reader: SpoolReader, sid: int, committed: int, rows: int) -> None:
    """Rows ``committed``..``rows`` as chunks, and the metrics of every step they touch that
    has none yet (the recorder stores a step's metrics when the next step begins)."""
    seq = next_seq(db, sid)
    for batch in reader.batches(committed, rows, 10 * CHUNK_FRAMES):
        chunks = [
            chunk_values(sid, seq + i, batch[start : start + CHUNK_FRAMES])
            for i, start in enumerate(range(0, len(batch), CHUNK_FRAMES))
        ]
        db.execute(insert(TelemetryChunk), chunks)
        seq += len(chunks)
    have = set(db.scalars(select(StepMetric.step).where(StepMetric.session_id == sid).distinct()))
    start = committed
    if committed > 0:  # back to the first row of the step the last commit was in
        before = reader.read(max(0, committed - MAX_STEP_ROWS), committed)[:, _STEP]
        other = np.flatnonzero(before != before[-1])
        start = committed - len(before) + (int(other[-1]) + 1 if len(other) else 0)
    steps: list[NDArray[np.float32]] = []
    tail = reader.read(start, rows)
    if len(tail):
        cuts = np.flatnonzero(np.diff(tail[:, _STEP])) + 1
        steps = [s for s in np.split(tail, cuts) if int(s[0, _STEP]) not in have]
    metrics = [
        {**m, "session_id": sid}
        for rows_of_step in steps
        for m in metrics_from_packed(rows_of_step)
    ]
    if metrics:
        db.execute(insert(StepMetric), metrics)
