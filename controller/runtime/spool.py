"""The loop's own spool: every telemetry frame of a session, on disk, written by the loop process.

Whatever happens to the server (SIGKILL, a store that stops taking writes, a queue that falls
behind), the frames a loop produced are in its spool: the server's recorder commits the store's
rows *from* the spool, and a restarted server imports the uncommitted tail of each spool it
finds (:mod:`sessions.spool_import`).

Promises:

* **never costs the tick a deadline**: one ``pwrite`` of the packed row and one of the header's
  16-byte progress word per tick (about 4 µs on a loaded 2-core machine), into the page cache;
  ``fdatasync`` runs in a thread of the loop process once a second (the syscall releases the
  GIL; the thread's own Python work is a few bytecodes). Plain writes, not a memory map: a
  mapped page the filesystem cannot back (a full disk, a file made immutable, a copy-on-write
  filesystem out of space) is a SIGBUS for the whole process, and this process holds the torque.
  A failed write is an ``OSError`` here, counted, and the loop goes on;
* **survives the death of either process**: what ``pwrite`` returned is in the kernel's page
  cache, so a SIGKILL of the server or of the loop loses nothing; a power cut loses at most the
  last second (the sync interval);
* **a full disk does not lose frames already promised room**: the file's blocks are allocated
  ahead of the rows (``posix_fallocate``, :data:`AHEAD_ROWS` at creation, topped up by the sync
  thread whenever less than half of that is left), so the tick's ``pwrite`` lands in blocks the
  filesystem already gave; a disk that fills up makes the *top-up* fail first (logged, retried
  each second) while the rows already allocated keep being written;
* **says what it holds**: the header carries the session id, the column layout, the row count,
  and the loop's first and last tick written (the progress word is written after its row, so a
  reader never sees a count whose row is not complete); frames the disk refused are counted
  with their time span (``lost``), which the recorder stores as a ``telemetry_dropped`` event.

Layout (little-endian): a 4096-byte header, then fixed-size float32 rows in the order of
:data:`~controller.runtime.telemetry.PACKED_COLUMNS` (116 bytes each, 23 kB per second at
200 Hz). Row ``i`` is tick ``first_tick + i`` unless frames were lost.

========  ======  ==========================================================================
offset    type    field
========  ======  ==========================================================================
0         8s      magic ``EXOSPOOL``
8         u32     version (1)
12        u32     header size (4096)
16        u32     columns
20        u32     row size, bytes
24        i64     session id
32        i64     pid of the loop process
40        u32     length of the metadata JSON at offset 128
48        u64     rows written            } the progress word, rewritten after each row
56        i64     last tick written (-1)  }
64        u64     frames lost (the disk refused them)
72        f64     first lost frame's time, s
80        f64     last lost frame's time, s
88        u32     closed (1: the loop ended and synced every row)
96        i64     first tick (-1: none yet)
104       f64     creation time (Unix, s)
128       JSON    metadata: ``{"columns": [...], ...}`` (the store it belongs to, dt)
========  ======  ==========================================================================
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import struct
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.errors import ExotutorError
from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame

LOG = logging.getLogger(__name__)

MAGIC = b"EXOSPOOL"
VERSION = 1
HEADER_BYTES = 4096
META_OFFSET = 128
SUFFIX = ".spool"
SYNC_INTERVAL_S = 1.0
AHEAD_ROWS = 200 * 120
"""Rows allocated ahead of the last written (two minutes at 200 Hz, 2.8 MB; 24 s at 1 kHz)."""

_FIXED = struct.Struct("<8sIIIIqqI")  # magic .. metadata length (offsets 0-43)
_PROGRESS = struct.Struct("<Qq")  # rows, last tick (offset 48)
_LOST = struct.Struct("<Qdd")  # lost, first lost t, last lost t (offset 64)
_CLOSED = struct.Struct("<I")  # offset 88
_FIRST = struct.Struct("<qd")  # first tick, creation time (offset 96)
_DTYPE = np.dtype("<f4")


class SpoolError(ExotutorError, OSError):
    """A spool file that cannot be created or is not a spool (wrong magic, version, size)."""


def spool_path(directory: str | Path, session_id: int) -> Path:
    """Where session ``session_id``'s spool lives in ``directory``."""
    return Path(directory) / f"session-{int(session_id)}{SUFFIX}"


def list_spools(directory: str | Path) -> list[Path]:
    """The spool files in ``directory`` (none if it does not exist), oldest session first."""
    path = Path(directory)
    if not path.is_dir():
        return []
    return sorted(path.glob(f"session-*{SUFFIX}"), key=lambda p: (len(p.name), p.name))


@dataclass(frozen=True, slots=True)
class SpoolHeader:
    """A snapshot of a spool's header.

    Attributes:
        session_id: the session it records.
        loop_pid: the process that writes it.
        columns: the column layout of a row.
        rows: rows written (complete).
        first_tick, last_tick: the loop's first and last tick written (-1: none).
        lost: frames the disk refused; ``lost_first_t_s``/``lost_last_t_s`` the latest run's span.
        closed: the loop ended and synced every row.
        created_wall_s: when the spool was created (Unix time, s).
        meta: the metadata JSON (``columns`` and what the writer added).
    """

    session_id: int
    loop_pid: int
    columns: tuple[str, ...]
    rows: int
    first_tick: int
    last_tick: int
    lost: int
    lost_first_t_s: float
    lost_last_t_s: float
    closed: bool
    created_wall_s: float
    meta: Mapping[str, Any]

    @property
    def row_bytes(self) -> int:
        return 4 * len(self.columns)


class SpoolWriter:
    """The loop process's side: appends one packed frame per tick (never raises from a tick).

    Args:
        path: the file to create (its directory is created; an existing file is replaced).
        session_id: the session it records (in the header).
        columns: the row layout (default :data:`PACKED_COLUMNS`).
        meta: more metadata for the header (JSON-serialisable: the store it belongs to ...).
        sync_interval_s: how often the sync thread calls ``fdatasync`` and tops up the
            allocation (0: never; tests).
        ahead_rows: rows of disk allocated ahead of the last written (0: none).

    Raises:
        SpoolError: the file could not be created (the caller decides whether to run without).
    """

    def __init__(
        self,
        path: str | Path,
        session_id: int,
        *,
        columns: Sequence[str] = PACKED_COLUMNS,
        meta: Mapping[str, Any] | None = None,
        sync_interval_s: float = SYNC_INTERVAL_S,
        ahead_rows: int = AHEAD_ROWS,
    ) -> None:
        self.path = Path(path)
        self.session_id = int(session_id)
        self.columns = tuple(columns)
        self.row_bytes = 4 * len(self.columns)
        meta_bytes = json.dumps({**dict(meta or {}), "columns": list(self.columns)}).encode()
        if META_OFFSET + len(meta_bytes) > HEADER_BYTES:
            raise SpoolError(f"spool metadata of {len(meta_bytes)} bytes: at most 3968")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError as err:
            raise SpoolError(f"spool {self.path}: {err.strerror or err}") from err
        self._fd = fd
        header = bytearray(HEADER_BYTES)
        _FIXED.pack_into(
            header,
            0,
            MAGIC,
            VERSION,
            HEADER_BYTES,
            len(self.columns),
            self.row_bytes,
            self.session_id,
            os.getpid(),
            len(meta_bytes),
        )
        _PROGRESS.pack_into(header, 48, 0, -1)
        _LOST.pack_into(header, 64, 0, float("nan"), float("nan"))
        _FIRST.pack_into(header, 96, -1, time.time())
        header[META_OFFSET : META_OFFSET + len(meta_bytes)] = meta_bytes
        try:
            if os.pwrite(fd, bytes(header), 0) != HEADER_BYTES:
                raise OSError("short write of the header")
            os.fdatasync(fd)
        except OSError as err:
            os.close(fd)
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise SpoolError(f"spool {self.path}: {err}") from err
        self.ahead_rows = max(0, int(ahead_rows))
        self.allocated_rows = 0
        """Rows whose blocks the filesystem has given (beyond them a write may meet ENOSPC)."""
        self._allocate(0)
        self.rows = 0
        self.ticks = 0
        """Frames offered (written or lost): the loop's tick index of the next frame."""
        self.lost = 0
        self._losing = False
        self._lost_first_t = float("nan")
        self.closed = False
        self._stop = threading.Event()
        self._sync: threading.Thread | None = None
        if sync_interval_s > 0:
            self._sync = threading.Thread(
                target=self._sync_every,
                args=(sync_interval_s,),
                name=f"spool-sync-{session_id}",
                daemon=True,
            )
            self._sync.start()

    # -- the tick's side -----------------------------------------------------------------------

    def append(self, frame: TelemetryFrame) -> bool:
        """Write one tick's frame; ``False`` (counted, with its time) if the disk refused it.

        The loop publishes exactly one frame per tick from tick 0, so the frames offered so
        far are the loop's tick index (:attr:`ticks`).
        """
        return self.append_row(frame.pack())

    def append_row(self, row: NDArray[np.float32]) -> bool:
        """:meth:`append` for a row already packed (float32, :attr:`columns` wide)."""
        tick = self.ticks
        self.ticks = tick + 1
        if self.closed:
            return False
        if row.dtype != _DTYPE or not row.flags.c_contiguous:
            row = np.ascontiguousarray(row, dtype=_DTYPE)
        try:
            written = os.pwrite(self._fd, row.data, HEADER_BYTES + self.rows * self.row_bytes)
            if written != self.row_bytes:
                raise OSError(f"short write ({written} of {self.row_bytes} bytes)")
            if self.rows == 0:
                os.pwrite(self._fd, _FIRST.pack(tick, time.time())[:8], 96)
            self.rows += 1
            os.pwrite(self._fd, _PROGRESS.pack(self.rows, tick), 48)
        except OSError:
            self._note_lost(float(row[0]))
            return False
        if self._losing:
            self._losing = False
        return True

    def _note_lost(self, t_s: float) -> None:
        if not self._losing:
            self._losing = True
            self._lost_first_t = t_s
            if self.lost == 0:
                LOG.error("spool %s: the disk refused a frame at %.3f s", self.path, t_s)
        self.lost += 1
        with contextlib.suppress(OSError):  # the header's page is allocated: this usually works
            os.pwrite(self._fd, _LOST.pack(self.lost, self._lost_first_t, t_s), 64)

    # -- the sync thread and the end ------------------------------------------------------------

    def _allocate(self, rows: int) -> None:
        """Allocate blocks up to ``rows + ahead_rows`` when less than half the margin is left."""
        if self.ahead_rows == 0 or self.allocated_rows - rows > self.ahead_rows // 2:
            return
        want = rows + self.ahead_rows
        try:
            os.posix_fallocate(
                self._fd,
                HEADER_BYTES + self.allocated_rows * self.row_bytes,
                (want - self.allocated_rows) * self.row_bytes,
            )
        except OSError as err:  # the rows already allocated still go in; retried next time
            LOG.warning(
                "spool %s: no disk space ahead (%s): %d rows left allocated",
                self.path,
                err.strerror or err,
                self.allocated_rows - rows,
            )
            return
        self.allocated_rows = want

    def _sync_every(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            self._allocate(self.rows)
            try:
                os.fdatasync(self._fd)
            except OSError as err:  # the rows stay in the page cache; the next sync retries
                LOG.warning("spool %s: sync failed: %s", self.path, err)

    def close(self) -> None:
        """Sync every row, mark the spool closed, close the file (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self._stop.set()
        if self._sync is not None:
            self._sync.join(5.0)
        try:
            os.fdatasync(self._fd)
            os.pwrite(self._fd, _CLOSED.pack(1), 88)
            os.fdatasync(self._fd)
        except OSError as err:
            LOG.warning("spool %s: not closed cleanly: %s", self.path, err)
        finally:
            os.close(self._fd)

    def __enter__(self) -> SpoolWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class SpoolReader:
    """The server's side: reads a spool while its loop writes it, or after (read-only).

    Reads with ``pread``, never a memory map (a file that shrinks or fails under a mapping is a
    SIGBUS in the server).

    Args:
        path: the spool file.

    Raises:
        SpoolError: no such file, or not a spool this version reads.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fd = os.open(self.path, os.O_RDONLY)
        except OSError as err:
            raise SpoolError(f"spool {self.path}: {err.strerror or err}") from err
        try:
            raw = os.pread(self._fd, HEADER_BYTES, 0)
            if len(raw) < HEADER_BYTES:
                raise SpoolError(f"spool {self.path}: header of {len(raw)} bytes, expected 4096")
            magic, version, size, columns, row_bytes, sid, pid, meta_len = _FIXED.unpack_from(raw)
            if magic != MAGIC or version != VERSION or size != HEADER_BYTES:
                raise SpoolError(f"spool {self.path}: not an exotutor spool of version {VERSION}")
            meta = json.loads(raw[META_OFFSET : META_OFFSET + meta_len].decode())
            if row_bytes != 4 * columns or len(meta.get("columns", ())) != columns:
                raise SpoolError(f"spool {self.path}: a damaged header (columns, row size)")
        except (SpoolError, struct.error, ValueError) as err:
            os.close(self._fd)
            if isinstance(err, SpoolError):
                raise
            raise SpoolError(f"spool {self.path}: a damaged header: {err}") from err
        self.session_id = int(sid)
        self.loop_pid = int(pid)
        self.meta: Mapping[str, Any] = meta
        self.columns = tuple(str(c) for c in meta["columns"])
        self.row_bytes = int(row_bytes)
        self._closed = False

    def header(self) -> SpoolHeader:
        """The header as it is now (the progress word read before any row it counts)."""
        raw = os.pread(self._fd, META_OFFSET, 0)
        rows, last_tick = _PROGRESS.unpack_from(raw, 48)
        lost, lost_first, lost_last = _LOST.unpack_from(raw, 64)
        (closed,) = _CLOSED.unpack_from(raw, 88)
        first_tick, created = _FIRST.unpack_from(raw, 96)
        return SpoolHeader(
            session_id=self.session_id,
            loop_pid=self.loop_pid,
            columns=self.columns,
            rows=int(rows),
            first_tick=int(first_tick),
            last_tick=int(last_tick),
            lost=int(lost),
            lost_first_t_s=float(lost_first),
            lost_last_t_s=float(lost_last),
            closed=bool(closed),
            created_wall_s=float(created),
            meta=self.meta,
        )

    def read(self, start: int, stop: int) -> NDArray[np.float32]:
        """Rows ``start`` to ``stop`` (exclusive; counted by the header's ``rows``), (n × columns).

        Raises:
            SpoolError: fewer bytes on disk than the header counted (a damaged file).
        """
        n = max(0, stop - start)
        if n == 0:
            return np.zeros((0, len(self.columns)), dtype=np.float32)
        data = os.pread(self._fd, n * self.row_bytes, HEADER_BYTES + start * self.row_bytes)
        if len(data) != n * self.row_bytes:
            raise SpoolError(
                f"spool {self.path}: rows {start}-{stop} counted, {len(data)} bytes on disk"
            )
        return np.frombuffer(data, dtype=_DTYPE).reshape(n, len(self.columns)).astype(np.float32)

    def batches(self, start: int, stop: int, size: int = 2000) -> Iterator[NDArray[np.float32]]:
        """Rows ``start`` to ``stop`` in batches of at most ``size`` (constant memory)."""
        for first in range(start, stop, size):
            yield self.read(first, min(stop, first + size))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            os.close(self._fd)

    def __enter__(self) -> SpoolReader:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = [
    "HEADER_BYTES",
    "SpoolError",
    "SpoolHeader",
    "SpoolReader",
    "SpoolWriter",
    "list_spools",
    "spool_path",
]
