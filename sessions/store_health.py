"""Whether the store can take writes now, as the writers found it: one shared answer.

A store fault (a file made read-only, a full disk, PostgreSQL stopped) must not take the server
down; it must be *seen*: the health endpoint and the dashboard say "recording suspended: the
database is unavailable" with the time it started, requests that need the store get 503, and
the recorder keeps what it could not write (in the loop's spool) until the store is back.
Every writer that meets a fault (the recorder's commits, a request's transaction) reports it
here, and every successful write reports the store back, so the state is what the store last
did, not a guess. Between writes a :class:`StoreWatch` probes the store (a one-row write), so
a fault is seen before anyone needs the store, and its end is seen when nobody writes.

Each change (available → unavailable and back) is logged (error, then warning with how long
it lasted) and passed to the listeners (:meth:`StoreHealth.add_listener`): the session
manager can pause its sessions on a fault, for instance.

Thread-safe: reports come from the recorders' writer threads, the request handlers and the
watch; listeners run on the reporting thread, outside the lock, and must not block.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

log = logging.getLogger(__name__)

WATCH_HEALTHY_S = 5.0
"""Seconds between probes while the store is available (the writers report faults too)."""
WATCH_FAULTED_S = 1.0
"""Seconds between probes while it is not: the banner clears within about a second."""


@dataclass(frozen=True, slots=True)
class StoreStatus:
    """A snapshot of :class:`StoreHealth`.

    Attributes:
        available: the last write succeeded (or none has failed yet).
        since_wall_s: when the current fault began (Unix time, s); None while available.
        reason: the fault's message, in words (empty while available).
        faults: writes that failed since the server started.
    """

    available: bool
    since_wall_s: float | None
    reason: str
    faults: int

    def as_json(self) -> dict[str, Any]:
        """The health endpoint's ``store`` object: ``since`` in ISO 8601 (UTC) or null."""
        since = (
            None
            if self.since_wall_s is None
            else datetime.fromtimestamp(self.since_wall_s, UTC).isoformat(timespec="seconds")
        )
        return {
            "available": self.available,
            "since": since,
            "reason": self.reason,
            "faults": self.faults,
        }


Listener = Callable[[StoreStatus], None]


def is_store_fault(exc: BaseException) -> bool:
    """Whether ``exc`` says the store cannot be used now (rather than a bad request or a bug).

    SQLAlchemy's ``OperationalError`` (locked, disk I/O error, disk full, read-only, connection
    refused or lost), ``InterfaceError`` and its pool's ``TimeoutError``, a bare
    ``DatabaseError`` (a file that is not a database), and the same from the drivers
    themselves (sqlite3, psycopg). Integrity and data errors are not faults of the store.
    """
    from sqlalchemy import exc as sa

    if isinstance(exc, sa.IntegrityError | sa.DataError | sa.ProgrammingError):
        return False
    if isinstance(exc, sa.OperationalError | sa.InterfaceError | sa.TimeoutError):
        return True
    if type(exc) is sa.DatabaseError or type(exc) is sa.InternalError:
        return True
    if isinstance(exc, sqlite3.IntegrityError | sqlite3.ProgrammingError | sqlite3.DataError):
        return False
    if isinstance(exc, sqlite3.OperationalError | sqlite3.InterfaceError):
        return True
    if type(exc) is sqlite3.DatabaseError:
        return True
    try:
        import psycopg
    except ImportError:  # pragma: no cover - psycopg is a dependency
        return False
    return isinstance(exc, psycopg.OperationalError | psycopg.InterfaceError)


def fault_reason(exc: BaseException) -> str:
    """The fault in a few words, from the driver's own message (first line, no SQL)."""
    orig = getattr(exc, "orig", None)
    text = str(orig if orig is not None else exc).strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    return first[:200]


class StoreHealth:
    """The store's availability as its writers last found it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._since_wall_s: float | None = None
        self._reason = ""
        self._faults = 0
        self._listeners: list[Listener] = []

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(status)`` on each change (on the reporting thread; never blocks)."""
        with self._lock:
            self._listeners.append(listener)

    def report_failure(self, reason: str) -> None:
        """A write failed; the first failure of a run sets the time it started."""
        with self._lock:
            self._faults += 1
            began = self._since_wall_s is None
            if began:
                self._since_wall_s = time.time()
            self._reason = reason
            status = self._status()
            listeners = list(self._listeners) if began else []
        if began:
            log.error(
                "the database is unavailable: %s; recording suspended, requests that need "
                "the store are answered 503",
                reason,
            )
        self._notify(listeners, status)

    def report_exception(self, exc: BaseException) -> bool:
        """Report ``exc`` if it is a store fault (:func:`is_store_fault`); whether it was."""
        if not is_store_fault(exc):
            return False
        self.report_failure(fault_reason(exc))
        return True

    def report_ok(self) -> None:
        """A write succeeded: the store is back (idempotent)."""
        with self._lock:
            since = self._since_wall_s
            self._since_wall_s = None
            self._reason = ""
            status = self._status()
            listeners = list(self._listeners) if since is not None else []
        if since is not None:
            log.warning("the database is available again after %.1f s", time.time() - since)
        self._notify(listeners, status)

    @property
    def available(self) -> bool:
        return self._since_wall_s is None

    def status(self) -> StoreStatus:
        with self._lock:
            return self._status()

    def _status(self) -> StoreStatus:
        return StoreStatus(
            available=self._since_wall_s is None,
            since_wall_s=self._since_wall_s,
            reason=self._reason,
            faults=self._faults,
        )

    @staticmethod
    def _notify(listeners: list[Listener], status: StoreStatus) -> None:
        for listener in listeners:
            try:
                listener(status)
            except Exception:  # a listener's bug must not turn into the writer's error
                log.exception("store health listener failed")


class StoreWatch:
    """A thread that probes the store between writes and reports to its :class:`StoreHealth`.

    Args:
        probe: one small write (raises on a fault), e.g. :meth:`sessions.db.Database.probe`.
        health: where the answer goes.
        healthy_s: seconds between probes while available; ``faulted_s`` while not.
    """

    def __init__(
        self,
        probe: Callable[[], None],
        health: StoreHealth,
        healthy_s: float = WATCH_HEALTHY_S,
        faulted_s: float = WATCH_FAULTED_S,
    ) -> None:
        self._probe = probe
        self.health = health
        self.healthy_s = healthy_s
        self.faulted_s = faulted_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="store-watch", daemon=True)

    def start(self) -> StoreWatch:
        self._thread.start()
        return self

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop probing (idempotent; a probe in progress is waited for up to ``timeout_s``)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def probe_once(self) -> bool:
        """Probe now; whether the store took the write."""
        try:
            self._probe()
        except Exception as err:
            if not self.health.report_exception(err):
                log.exception("store probe failed")
                self.health.report_failure(fault_reason(err))
            return False
        self.health.report_ok()
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.healthy_s if self.health.available else self.faulted_s):
            self.probe_once()
