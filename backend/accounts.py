"""Accounts that can be disabled and tokens that can be revoked, without a database read on
every request or on the e-stop.

Every token carries its user's ``token_version``. A logout, a password change or a disable
raises the version, so every token issued before stops working at once. The server keeps
each user's ``(token_version, disabled)`` in :class:`AccountCache`: a change made through
this server (:func:`revoke`) is in force immediately; one made by ``exotutor users …`` in another process
within :data:`REFRESH_S` (a background thread re-reads the users it has seen). Open
sockets check the cache about once a second and close with 4401 when their token is revoked.

The e-stop accepts any correctly signed token, revoked or not: stopping is always safe, and it
must not wait on the database.

:class:`StreamTickets` hands out short-lived single-use tickets for the telemetry socket, so
a bearer token never appears in a URL; each user holds at most a few unused ones at once, so
one account taking tickets in a loop is refused (429) and nobody else is.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass

from sqlalchemy import select

from sessions.db import Database
from sessions.errors import NotFoundError
from sessions.models import User
from sessions.repository import update_account

LOG = logging.getLogger(__name__)
REFRESH_S = 1.0
TICKET_TTL_S = 30.0
TICKETS_PER_USER = 64
"""Unused tickets one user may hold at once (a dashboard takes one per socket it opens, and
a user may hold 16 sockets): beyond, that user's requests answer 429 until some expire."""
TICKETS_IN_ALL = 200_000
"""Unused tickets of everyone together: a bound on memory only (each user's is far lower)."""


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


def revoke(
    database: Database,
    accounts: AccountCache,
    user_id: int,
    *,
    disabled: bool | None = None,
    password: str | None = None,
    role: str | None = None,
    actor: str | None = None,
    action: str | None = None,
) -> User:
    """Change a user (or nothing) and revoke all their tokens, in force here at once; with
    ``actor`` and ``action``, an audit row of the change in the same transaction.

    Raises:
        NotFoundError: no user ``user_id``.
    """
    with database.transaction() as db:
        user = db.get(User, user_id)
        if user is None:
            raise NotFoundError(f"user {user_id} does not exist")
        before = (user.role, bool(user.disabled))
        update_account(db, user, disabled=disabled, password=password, role=role)
        if actor is not None and action is not None:
            from backend.audit import record

            details: dict[str, object] = {"user_id": user.id}
            if role is not None:
                details |= {"from": before[0], "to": user.role}
            if disabled is not None:
                details |= {"was_disabled": before[1], "disabled": bool(user.disabled)}
            record(db, actor, action, f"user {user.username}", details)
        accounts.put(user.id, AccountState(user.token_version, bool(user.disabled)))
        db.expunge(user)
        return user


@dataclass(frozen=True, slots=True)
class _Ticket:
    token: str
    expires: float
    owner: str


class StreamTickets:
    """Single-use tickets for the telemetry socket, each standing for one bearer token;
    at most ``per_user`` unused ones per user at once."""

    def __init__(
        self,
        ttl_s: float = TICKET_TTL_S,
        per_user: int = TICKETS_PER_USER,
        in_all: int = TICKETS_IN_ALL,
    ) -> None:
        self.ttl_s = ttl_s
        self.per_user = per_user
        self.in_all = in_all
        self._tickets: dict[str, _Ticket] = {}  # insertion order is expiry order
        self._per_owner: dict[str, deque[float]] = {}  # expiry times of unused tickets
        self._lock = threading.Lock()

    def _expire(self, now: float) -> None:
        while self._tickets:
            key, oldest = next(iter(self._tickets.items()))
            if oldest.expires >= now:
                break
            del self._tickets[key]
            self._forget(oldest)

    def _forget(self, ticket: _Ticket) -> None:
        held = self._per_owner.get(ticket.owner)
        if held is None:
            return
        with contextlib.suppress(ValueError):
            held.remove(ticket.expires)
        if not held:
            del self._per_owner[ticket.owner]

    def issue(self, token: str, owner: str = "") -> str:
        """A new ticket for ``token``, held by ``owner`` (the user).

        Raises:
            RateLimitError: ``owner`` holds ``per_user`` unused tickets already (429, with
                the seconds until the oldest expires).
            OverflowError: everyone's together reach ``in_all`` (memory's bound).
        """
        from backend.throttle import RateLimitError

        now = time.monotonic()
        ticket = secrets.token_urlsafe(24)
        with self._lock:
            self._expire(now)
            held = self._per_owner.setdefault(owner, deque())
            if len(held) >= self.per_user:
                raise RateLimitError(
                    f"stream tickets: at most {self.per_user} unused at once per user (each "
                    f"is good for {self.ttl_s:g} s); use or let some expire first",
                    held[0] - now,
                )
            if len(self._tickets) >= self.in_all:
                raise OverflowError("too many open stream tickets")
            expires = now + self.ttl_s
            self._tickets[ticket] = _Ticket(token, expires, owner)
            held.append(expires)
        return ticket

    def held(self, owner: str) -> int:
        """Unused, unexpired tickets ``owner`` holds now."""
        with self._lock:
            self._expire(time.monotonic())
            return len(self._per_owner.get(owner, ()))

    def redeem(self, ticket: str) -> str | None:
        """The token a ticket stands for, once (None: unknown, used or expired)."""
        with self._lock:
            entry = self._tickets.pop(ticket, None)
            if entry is not None:
                self._forget(entry)
        if entry is None or entry.expires < time.monotonic():
            return None
        return entry.token
