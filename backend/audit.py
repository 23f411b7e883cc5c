"""What the server writes to the audit log besides the e-stop's and the sessions' own rows: who
changed which account (added, role, disabled, enabled, password reset), a user name under
login attack, and who read which patient's data (reports, telemetry, FHIR, the session view
and summary).

Every row says who (``actor``), what (``action``, ``subject``, ``details``) and when (``at``);
``GET /api/admin/audit`` filters them and the admin screen shows them.

A read is recorded once per reader, thing and session per :data:`READ_REPEAT_S` (the
dashboard polls a running session's view several times a second: one row per look, not per
poll), through the server's one audit writer (:class:`backend.estop.AuditWriter`, its own
thread, retrying): the request never waits for the row, and a row is never written while the
request's own read still holds the store (SQLite's rollback journal makes a writer wait for
every reader). A read whose row cannot be written is still served (the writer logs the
failure): a clinician is never denied a patient's report by the audit.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from backend.estop import AuditWriter
from backend.throttle import NameUnderAttack
from sessions.db import Database
from sessions.repository import add_audit_record

LOG = logging.getLogger(__name__)
READ_REPEAT_S = 600.0
"""How long one reader's further reads of the same thing of one session add no row, s."""

ACCOUNT_ACTIONS = (
    "user_add",
    "user_role",
    "user_disable",
    "user_enable",
    "user_password",
    "user_sites",
)
"""The account changes on record (``subject``: ``user NAME``; ``user_sites``: the
memberships ``from`` → ``to``), through the API and the command line alike."""
SITE_ACTIONS = ("site_add",)
"""Site changes on record (``subject``: ``site NAME``)."""
READ_ACTION = "read"
"""A read of a patient's data (``subject``: ``session ID`` or ``patient ID``, ``details.what``:
which file or view)."""
ATTACK_ACTION = "login_attack"
"""A user name that keeps failing to log in (``subject``: ``user NAME``)."""


def record(
    db: Session, actor: str, action: str, subject: str, details: dict[str, Any] | None = None
) -> None:
    """Add one audit row inside the caller's transaction (committed with its change)."""
    add_audit_record(db, actor, action, subject, details)


def report_attack(database: Database, attack: NameUnderAttack, address: str) -> None:
    """Write a name-under-attack row (its own transaction; a failure is only logged)."""
    LOG.warning(
        "login: %d failed logins for the name %r from %d address(es)",
        attack.failures,
        attack.username,
        len(attack.addresses),
    )
    try:
        with database.transaction() as db:
            record(
                db,
                "server",
                ATTACK_ACTION,
                f"user {attack.username}",
                {
                    "failures": attack.failures,
                    "addresses": attack.addresses,
                    "last_address": address,
                    "locked": False,
                },
            )
    except Exception as err:
        LOG.error("audit: the login-attack row for %r was not written: %s", attack.username, err)


class ReadLog:
    """Records reads of patient data, at most once per (reader, thing, session) per
    ``repeat_s`` (see the module's docstring)."""

    def __init__(
        self,
        audit: AuditWriter,
        repeat_s: float = READ_REPEAT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.audit = audit
        self.repeat_s = repeat_s
        self._clock = clock
        self._seen: dict[tuple[str, str, str], float] = {}
        self._lock = threading.Lock()

    def read(self, actor: str, what: str, session_id: int) -> bool:
        """Record that ``actor`` read ``what`` of session ``session_id`` (False: recorded
        within ``repeat_s`` already); the row is queued, never waited for."""
        return self._read(actor, what, f"session {session_id}")

    def read_patient(self, actor: str, what: str, patient_id: int) -> bool:
        """Record that ``actor`` read ``what`` (the record, the progress) of a patient."""
        return self._read(actor, what, f"patient {patient_id}")

    def _read(self, actor: str, what: str, subject: str) -> bool:
        now = self._clock()
        key = (actor, what, subject)
        with self._lock:
            last = self._seen.get(key)
            if last is not None and now - last < self.repeat_s:
                return False
            self._seen[key] = now
            if len(self._seen) > 50_000:
                self._seen = {k: t for k, t in self._seen.items() if now - t < self.repeat_s}
        self.audit.submit(actor, READ_ACTION, subject, {"what": what})
        return True


async def _read_log(request: Request) -> ReadLog:
    return request.app.state.read_log


Reads = Annotated[ReadLog, Depends(_read_log)]
"""The server's :class:`ReadLog` (a handler names it to record what it served)."""
