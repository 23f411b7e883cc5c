"""Raw telemetry in chunks: float32 arrays of consecutive frames, one row per chunk.

A second of 200 Hz telemetry (200 frames × 29 values) is 23 kB; keeping it as one binary
value per chunk, rather than a row per tick, keeps the table small and the writes few, and a
session still re-plots and replays tick by tick (:func:`iter_frames`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, insert, select
from sqlalchemy.orm import Session

from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame
from sessions.errors import StoreConfigError
from sessions.models import TelemetryChunk, TherapySession

ENCODING = "f4le"
"""Little-endian float32, row-major (frames × columns)."""

_DTYPE = np.dtype("<f4")


def encode(rows: NDArray[np.floating]) -> bytes:
    """``rows`` (frames × columns) as the bytes of a chunk."""
    return np.ascontiguousarray(rows, dtype=_DTYPE).tobytes()


def decode(data: bytes, frames: int, columns: int, encoding: str = ENCODING) -> NDArray[np.float32]:
    """The (frames × columns) float32 array of a chunk.

    Raises:
        StoreConfigError: an unknown encoding or a size that does not match.
    """
    if encoding != ENCODING:
        raise StoreConfigError(
            f"telemetry_chunks.encoding = {encoding!r}: allowed value is {ENCODING}"
        )
    values = np.frombuffer(data, dtype=_DTYPE)
    if values.size != frames * columns:
        raise StoreConfigError(
            f"telemetry chunk of {values.size} values: expected {frames} × {columns}"
        )
    return values.reshape(frames, columns).astype(np.float32)


def chunk_values(session_id: int, seq: int, rows: NDArray[np.floating]) -> dict[str, object]:
    """The column values of one chunk row (for a Core ``insert``). Column 0 is ``t_s``."""
    rows = np.asarray(rows)
    return {
        "session_id": session_id,
        "seq": seq,
        "t_start_s": float(rows[0, 0]),
        "t_end_s": float(rows[-1, 0]),
        "frames": int(rows.shape[0]),
        "columns": int(rows.shape[1]),
        "encoding": ENCODING,
        "data": encode(rows),
    }


def next_seq(db: Session, session_id: int) -> int:
    """The sequence number the next chunk of ``session_id`` takes."""
    last = db.scalar(
        select(func.max(TelemetryChunk.seq)).where(TelemetryChunk.session_id == session_id)
    )
    return 0 if last is None else int(last) + 1


def append_rows(
    db: Session, session_id: int, rows: NDArray[np.floating], chunk_frames: int = 200
) -> int:
    """Store ``rows`` as chunks of at most ``chunk_frames`` frames; returns the chunk count.

    Raises:
        StoreConfigError: ``rows`` whose width is not :data:`PACKED_COLUMNS`'s.
    """
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != len(PACKED_COLUMNS):
        raise StoreConfigError(
            f"telemetry rows of shape {rows.shape}: expected (frames, {len(PACKED_COLUMNS)})"
        )
    seq = next_seq(db, session_id)
    values = [
        chunk_values(session_id, seq + i, rows[start : start + chunk_frames])
        for i, start in enumerate(range(0, rows.shape[0], chunk_frames))
    ]
    if values:
        db.execute(insert(TelemetryChunk), values)
    return len(values)


@dataclass(frozen=True, slots=True)
class TelemetryTable:
    """A session's telemetry: one row per stored frame, named columns."""

    columns: tuple[str, ...]
    rows: NDArray[np.float32]

    def column(self, name: str) -> NDArray[np.float32]:
        """One column by name (e.g. ``"q_rad[knee]"``).

        Raises:
            KeyError: a column the session did not record (the message lists them).
        """
        try:
            return self.rows[:, self.columns.index(name)]
        except ValueError as err:
            raise KeyError(
                f"telemetry column {name!r}; recorded: {', '.join(self.columns)}"
            ) from err

    def joint(self, field: str) -> NDArray[np.float32]:
        """A per-joint field (``"q_rad"``, ...) as (frames, 3), hip, knee, ankle."""
        return np.column_stack([self.column(f"{field}[{j}]") for j in ("hip", "knee", "ankle")])

    def __len__(self) -> int:
        return int(self.rows.shape[0])


def telemetry_columns(db: Session, session_id: int) -> tuple[str, ...]:
    """The column names a session's telemetry was recorded with."""
    session = db.get(TherapySession, session_id)
    columns: Sequence[str] = (session.telemetry_columns if session else None) or PACKED_COLUMNS
    return tuple(columns)


def iter_chunks(db: Session, session_id: int) -> Iterator[NDArray[np.float32]]:
    """The stored frames one chunk at a time, streamed from the database (constant memory:
    an export of a long session never holds it whole)."""
    stmt = (
        select(
            TelemetryChunk.data,
            TelemetryChunk.frames,
            TelemetryChunk.columns,
            TelemetryChunk.encoding,
        )
        .where(TelemetryChunk.session_id == session_id)
        .order_by(TelemetryChunk.seq)
        .execution_options(yield_per=8)
    )
    for chunk in db.execute(stmt):
        yield decode(chunk.data, chunk.frames, chunk.columns, chunk.encoding)


def read_telemetry(db: Session, session_id: int) -> TelemetryTable:
    """Every stored frame of a session, in order."""
    columns = telemetry_columns(db, session_id)
    arrays = list(iter_chunks(db, session_id))
    rows = np.concatenate(arrays) if arrays else np.zeros((0, len(columns)), dtype=np.float32)
    return TelemetryTable(columns, rows)


def iter_frames(db: Session, session_id: int) -> Iterator[TelemetryFrame]:
    """The stored frames as :class:`TelemetryFrame` (a replay of the session)."""
    for row in read_telemetry(db, session_id).rows:
        yield TelemetryFrame.unpack(row)
