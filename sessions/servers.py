"""The servers that share this database: each registers itself at start (name, URL) and
keeps a heartbeat, so its peers know where a device's owner is and whether it was alive.

A row is never deleted when its server stops: a peer's e-stop then still tries it and says it
was not reached, rather than forgetting it silently. Like :mod:`sessions.repository`, every
function takes an ORM session and leaves committing to the caller.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from sessions.models import Server, utcnow


def register_server(db: Session, name: str, url: str, now: datetime | None = None) -> Server:
    """This server, as ``name`` at ``url``, started now (an existing row is taken over: a
    restarted server, or one whose URL changed)."""
    now = now or utcnow()
    server = db.scalar(select(Server).where(Server.name == name))
    if server is None:
        server = Server(name=name, url=url, started_at=now, heartbeat_at=now)
        db.add(server)
    else:
        server.url, server.started_at, server.heartbeat_at = url, now, now
    db.flush()
    return server


def beat(db: Session, name: str, url: str, now: datetime | None = None) -> None:
    """The server ``name`` is alive now (re-registered if its row went missing)."""
    server = db.scalar(select(Server).where(Server.name == name))
    if server is None:
        register_server(db, name, url, now)
        return
    server.heartbeat_at = now or utcnow()
    db.flush()


def list_servers(db: Session) -> list[Server]:
    """Every registered server, by name."""
    return list(db.scalars(select(Server).order_by(Server.name)))
