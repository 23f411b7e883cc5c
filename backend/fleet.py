"""Several servers on one database: this server's name and URL among its peers, the devices
each owns, and the refusal of what only a device's own server may do.

A hospital that outgrows one server runs several on one PostgreSQL, each wired to some of
the exoskeletons. A device's ``owner_host`` names the server it is wired to (None: any
server, as on a single server). Every server registers itself in the ``servers`` table at
start (:mod:`sessions.servers`) and, on a shared database server (not SQLite, which one
server uses alone), beats every :data:`HEARTBEAT_S`; the peers' names and
URLs are cached here, refreshed with each beat, so the e-stop's forwarding
(:mod:`backend.estop_forward`) reads no database.

A session runs on its device's server: the others show it from the store (state, figures)
and answer 409 naming the owner for anything that needs its loop (start, pause, resume,
stop, live changes, a safety reset).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from datetime import datetime

from backend.errors import ConflictError
from backend.settings import Settings
from sessions.db import Database
from sessions.models import TherapySession, utcnow
from sessions.servers import beat, list_servers, register_server

LOG = logging.getLogger(__name__)
HEARTBEAT_S = 5.0
"""How often a server writes its heartbeat and re-reads its peers."""
REREAD_S = 1.0
"""A device naming a server not among the peers re-reads them at most this often (a list
of many sessions reads them once)."""


@dataclass(frozen=True, slots=True)
class Peer:
    """Another server sharing the database, as last read."""

    name: str
    url: str | None
    """Its base URL (None: never registered, e.g. a device names a server not yet started)."""
    heartbeat_at: datetime | None = None

    def described(self) -> str:
        """``'NAME' (URL)`` for a message."""
        return f"{self.name!r} ({self.url or 'not registered: never started'})"


class Fleet:
    """This server among the servers of one database.

    Args:
        settings: its name (``server_name``) and URL (``public_url``) come from here.
        database: the shared store.
    """

    def __init__(self, settings: Settings, database: Database) -> None:
        self.name = settings.own_name()
        self.url = settings.own_url()
        self.timeout_s = settings.peer_timeout_s
        self.database = database
        self._peers: dict[str, Peer] = {}
        self._read_at = -REREAD_S  # time.monotonic() of the last read of the peers
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-heartbeat", daemon=True)

    def open(self) -> Fleet:
        """Register this server (a store that fails now is retried by the heartbeat)."""
        try:
            with self.database.transaction() as db:
                register_server(db, self.name, self.url)
            self.refresh()
        except Exception as err:  # the store is down: the heartbeat registers it later
            LOG.warning("server %r not registered yet: %s", self.name, err)
        if self.database.engine.dialect.name != "sqlite":  # SQLite: one server, no peers
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                with self.database.transaction() as db:
                    beat(db, self.name, self.url)
                self.refresh()
            except Exception as err:  # the store's faults are its health's business
                LOG.warning("server heartbeat not written: %s", err)

    def refresh(self) -> None:
        """Re-read the peers from the store."""
        with self.database.session() as db:
            peers = {
                s.name: Peer(s.name, s.url, s.heartbeat_at)
                for s in list_servers(db)
                if s.name != self.name and s.url != self.url  # this one under an old name
            }
        with self._lock:
            self._peers = peers
            self._read_at = time.monotonic()

    def peers(self) -> list[Peer]:
        """The other servers, as last read (no database)."""
        with self._lock:
            return sorted(self._peers.values(), key=lambda p: p.name)

    def owner(self, owner_host: str | None) -> Peer | None:
        """The other server a device with this ``owner_host`` is wired to; None where it is
        this one's (or any server's). A name not among the cached peers is looked up in the
        store (so never call this on the event loop)."""
        if owner_host is None or owner_host == self.name:
            return None
        with self._lock:
            peer = self._peers.get(owner_host)
        if peer is None and time.monotonic() - self._read_at >= REREAD_S:
            try:  # a server that registered since the last beat
                self.refresh()
            except Exception as err:
                LOG.warning("servers not read: %s", err)
            with self._lock:
                peer = self._peers.get(owner_host)
        return peer if peer is not None else Peer(owner_host, None)

    def session_owner(self, session: TherapySession) -> Peer | None:
        """The other server ``session`` runs on (its device's), or None: this one."""
        device = session.device
        return self.owner(device.owner_host if device is not None else None)

    def require_here(self, session: TherapySession) -> None:
        """Raises ConflictError naming the owner where ``session`` runs on another server."""
        peer = self.session_owner(session)
        if peer is not None:
            assert session.device is not None  # an owner is a device's
            raise ConflictError(
                f"session {session.id} runs on server {peer.described()}, which device "
                f"{session.device.name!r} is wired to; this server {self.name!r} shows it "
                "read-only: act on it there"
            )

    def age_s(self, peer: Peer) -> float | None:
        """Seconds since ``peer``'s last heartbeat (None: never)."""
        if peer.heartbeat_at is None:
            return None
        return max(0.0, (utcnow() - peer.heartbeat_at).total_seconds())
