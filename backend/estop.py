"""The e-stop latch that survives a restart, and the audit trail that never delays it.

The latch is one small JSON file next to the database (the data directory), written
atomically — a temporary file, fsynced, renamed over the old one, the directory fsynced — before
the e-stop's reply leaves, so a server that restarts (or crashes) after an e-stop comes back
latched, and sessions stay refused until a therapist resets it.

Audit entries of e-stops and resets go through :class:`AuditWriter`: a thread of its own that
writes them after the reply, retrying while the database is locked or down; a failed write is
logged, never turned into the e-stop's error.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import tempfile
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sessions.db import Database
from sessions.models import AuditRecord

LOG = logging.getLogger(__name__)
LATCH_FILE = "estop-latch.json"


@dataclass(frozen=True, slots=True)
class LatchState:
    latched: bool
    by: str = ""
    at: str = ""
    """ISO time of the last change (UTC)."""


class EStopLatch:
    """The global e-stop latch, in memory and in ``directory/estop-latch.json``.

    Args:
        directory: where the file lives (created if missing).
    """

    def __init__(self, directory: Path) -> None:
        self.path = Path(directory) / LATCH_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self.state = self._load()

    @property
    def latched(self) -> bool:
        return self.state.latched

    def _load(self) -> LatchState:
        try:
            data = json.loads(self.path.read_text("utf-8"))
        except FileNotFoundError:
            return LatchState(False)
        except (OSError, ValueError) as err:  # unreadable: the safe reading is "latched"
            LOG.error("e-stop latch file %s unreadable (%s): treated as latched", self.path, err)
            return LatchState(True, "unreadable latch file")
        return LatchState(
            bool(data.get("latched", True)), str(data.get("by", "")), str(data.get("at", ""))
        )

    def set(self, latched: bool, by: str) -> LatchState:
        """Change the latch and make it durable before returning."""
        state = self.mark(latched, by)
        self.persist()
        return state

    def mark(self, latched: bool, by: str) -> LatchState:
        """Change the latch in memory only (in force at once); :meth:`persist` writes it."""
        state = LatchState(latched, by, datetime.now(UTC).isoformat(timespec="seconds"))
        self.state = state
        return state

    def persist(self) -> None:
        """Write the latch as it is now (atomic, fsynced); safe from any thread."""
        with self._lock:
            self._write(self.state)

    def _write(self, state: LatchState) -> None:
        payload = json.dumps({"latched": state.latched, "by": state.by, "at": state.at})
        directory = self.path.parent
        fd, tmp = tempfile.mkstemp(prefix=".estop-", dir=directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        with contextlib.suppress(OSError):  # not every file system lets a directory be synced
            dir_fd = os.open(directory, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)


class AuditWriter:
    """Writes audit records from its own thread, retrying, so no caller waits on the database.

    Args:
        database: where the records go.
        retry_s: pause between attempts while a write fails.
        attempts: tries per record before it is logged as lost.
    """

    def __init__(self, database: Database, retry_s: float = 0.5, attempts: int = 120) -> None:
        self.database = database
        self.retry_s = retry_s
        self.attempts = attempts
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="audit-writer", daemon=True)
        self._thread.start()

    def submit(self, actor: str, action: str, subject: str, details: dict[str, Any]) -> None:
        """Queue one record (never blocks)."""
        self._queue.put(
            {
                "actor": actor,
                "action": action,
                "subject": subject,
                "details": details,
                "at": datetime.now(UTC),
            }
        )

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until every queued record is written (tests, shutdown)."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        return not self._queue.unfinished_tasks

    def close(self, timeout_s: float = 5.0) -> None:
        self.flush(timeout_s)
        self._queue.put(None)
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            record = self._queue.get()
            try:
                if record is None:
                    return
                self._write(record)
            finally:
                self._queue.task_done()

    def _write(self, record: dict[str, Any]) -> None:
        for attempt in range(1, self.attempts + 1):
            try:
                with self.database.transaction() as db:
                    db.add(AuditRecord(**record))
                return
            except Exception as err:  # locked, disconnected ...: try again, never give up quietly
                if attempt == self.attempts:
                    LOG.error("audit record lost after %d attempts: %s (%s)", attempt, record, err)
                    return
                LOG.warning("audit write failed (attempt %d): %s", attempt, err)
                time.sleep(self.retry_s)
