"""Accounts that can be disabled and tokens that can be revoked, without a database read on
every request or on the e-stop.

Every token carries its user's ``token_version``. A logout, a password change or a disable
raises the version, so every token issued before stops working at once. The server keeps
each user's ``(token_version, disabled)`` in :class:`AccountCache`: a change made through
this server is in force immediately; one made by ``exotutor users …`` in another process
within :data:`REFRESH_S` (a background thread re-reads the users it has seen). Open
sockets check the cache about once a second and close with 4401 when their token is revoked.

The e-stop accepts any correctly signed token, revoked or not: stopping is always safe, and it
must not wait on the database.

:class:`StreamTickets` hands out short-lived single-use tickets for the telemetry socket, so
a bearer token never appears in a URL.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass

from sqlalchemy import select

from sessions.db import Database
from sessions.models import User

LOG = logging.getLogger(__name__)
REFRESH_S = 1.0
TICKET_TTL_S = 30.0


@dataclass(frozen=True, slots=True)
class AccountState:
    token_version: int
    disabled: bool


class AccountCache:
    """Users' token versions and disabled flags, kept fresh from the store."""

    def __init__(self, database: Database, refresh_s: float = REFRESH_S) -> None:
        self.database = database
        self.refresh_s = refresh_s
        self._states: dict[int, tuple[AccountState, float]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="account-cache", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def cached(self, user_id: int) -> AccountState | None:
        """The last known state (no database), None if never read."""
        with self._lock:
            entry = self._states.get(user_id)
        return entry[0] if entry else None

    def state(self, user_id: int) -> AccountState | None:
        """The state, read from the store when the cached one is older than ``refresh_s``
        (None: no such user)."""
        with self._lock:
            entry = self._states.get(user_id)
        if entry is not None and time.monotonic() - entry[1] <= self.refresh_s:
            return entry[0]
        return self._read(user_id)

    def put(self, user_id: int, state: AccountState) -> None:
        """What this server just wrote (in force for every request from now on)."""
        with self._lock:
            self._states[user_id] = (state, time.monotonic())

    def _read(self, user_id: int) -> AccountState | None:
        with self.database.session() as db:
            row = db.execute(
                select(User.token_version, User.disabled).where(User.id == user_id)
            ).first()
        if row is None:
            with self._lock:
                self._states.pop(user_id, None)
            return None
        state = AccountState(int(row[0]), bool(row[1]))
        self.put(user_id, state)
        return state

    def _run(self) -> None:
        while not self._stop.wait(self.refresh_s):
            with self._lock:
                ids = list(self._states)
            if not ids:
                continue
            try:
                with self.database.session() as db:
                    rows = db.execute(
                        select(User.id, User.token_version, User.disabled).where(User.id.in_(ids))
                    ).all()
                seen = {int(r[0]) for r in rows}
                for uid, version, disabled in rows:
                    self.put(int(uid), AccountState(int(version), bool(disabled)))
                with self._lock:
                    for uid in set(ids) - seen:  # deleted users
                        self._states.pop(uid, None)
            except Exception as err:  # the store is down: keep the last known states
                LOG.warning("account cache refresh failed: %s", err)


@dataclass(frozen=True, slots=True)
class _Ticket:
    token: str
    expires: float


class StreamTickets:
    """Single-use tickets for the telemetry socket, each standing for one bearer token."""

    def __init__(self, ttl_s: float = TICKET_TTL_S) -> None:
        self.ttl_s = ttl_s
        self._tickets: dict[str, _Ticket] = {}
        self._lock = threading.Lock()

    def issue(self, token: str) -> str:
        now = time.monotonic()
        ticket = secrets.token_urlsafe(24)
        with self._lock:
            for key in [k for k, t in self._tickets.items() if t.expires < now]:
                del self._tickets[key]
            if len(self._tickets) > 10_000:
                raise OverflowError("too many open stream tickets")
            self._tickets[ticket] = _Ticket(token, now + self.ttl_s)
        return ticket

    def redeem(self, ticket: str) -> str | None:
        """The token a ticket stands for, once (None: unknown, used or expired)."""
        with self._lock:
            entry = self._tickets.pop(ticket, None)
        if entry is None or entry.expires < time.monotonic():
            return None
        return entry.token
