"""The dependencies the routers share, as ``Annotated`` types a handler names in its signature.

The store (the database, a write transaction, or a read session), the session manager, the
settings, the account cache, a session's id in the path, and the caller holding the right a route needs (checked
by :mod:`backend.security`). The caller's sites bound every per-patient route here, once:
:data:`VisibleSession` and :data:`VisiblePatient` resolve a path's id for the caller and answer
404 for one of a site they are not in (:mod:`backend.scope`); :data:`Scoped` is the caller's
scope for lists and creations. Each reads what :func:`backend.app.create_app` put on
``app.state``; none adds a parameter to the OpenAPI schema besides the path's id.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status
from sqlalchemy.orm import Session

from backend.accounts import AccountCache
from backend.manager import SessionManager
from backend.scope import Scope, scope_of, visible_device, visible_patient, visible_session
from backend.security import Principal, current_principal, require, signed_principal
from backend.settings import Settings
from sessions.db import Database
from sessions.repository import get_session


# ``async``: a plain ``def`` dependency runs on FastAPI's worker threads, and the e-stop, which
# uses the manager, must never wait for one (a login flood fills them). These only read an
# attribute, so none needs a thread.
async def _database(request: Request) -> Database:
    return request.app.state.database


async def _manager(request: Request) -> SessionManager:
    return request.app.state.manager


async def _settings(request: Request) -> Settings:
    return request.app.state.settings


async def _accounts(request: Request) -> AccountCache:
    return request.app.state.accounts


def _db(database: Annotated[Database, Depends(_database)]) -> Iterator[Session]:
    with database.transaction() as db:
        yield db


def _read_db(database: Annotated[Database, Depends(_database)]) -> Iterator[Session]:
    with database.session() as db:
        yield db


Store = Annotated[Database, Depends(_database)]
"""The database itself: for a handler that opens its own sessions (a stream, a report)."""
# "function": commit before the response leaves, so a client never reads ahead of its write.
DB = Annotated[Session, Depends(_db, scope="function")]
ReadDB = Annotated[Session, Depends(_read_db, scope="function")]
"""Reads (lists, reports) do not take SQLite's write lock: the recorder keeps writing."""
Manager = Annotated[SessionManager, Depends(_manager)]
AppSettings = Annotated[Settings, Depends(_settings)]
Accounts = Annotated[AccountCache, Depends(_accounts)]
"""Users' token versions and disabled flags: a change written here is in force at once."""
SessionId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A session's id")]

CurrentUser = Annotated[Principal, Depends(current_principal)]
SignedUser = Annotated[Principal, Depends(signed_principal)]
"""Any correctly signed token: pressing the e-stop is always safe, and waits on nothing."""
Therapist = Annotated[Principal, Depends(require("therapist"))]
Researcher = Annotated[Principal, Depends(require("researcher"))]
Admin = Annotated[Principal, Depends(require("admin"))]


def _scope(principal: CurrentUser, database: Store) -> Scope:
    with database.session() as db:
        return scope_of(db, principal)


Scoped = Annotated[Scope, Depends(_scope)]
"""The caller's sites (what lists filter by, where a new patient may go)."""
PatientId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A patient's id")]


def _visible_session(session_id: SessionId, scope: Scoped, database: Store) -> int:
    with database.session() as db:
        visible_session(db, scope, session_id)
    return session_id


def _visible_patient(patient_id: PatientId, scope: Scoped, database: Store) -> int:
    with database.session() as db:
        visible_patient(db, scope, patient_id)
    return patient_id


DeviceId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A device's id")]


def _visible_device(device_id: DeviceId, scope: Scoped, database: Store) -> int:
    with database.session() as db:
        visible_device(db, scope, device_id)
    return device_id


VisibleDevice = Annotated[int, Depends(_visible_device)]
"""A device's id in the path, of one of the caller's sites (404 otherwise, as unknown)."""
VisibleSession = Annotated[int, Depends(_visible_session)]
"""A session's id in the path, of a patient the caller may see (404 otherwise, as unknown)."""


def _here_session(session_id: VisibleSession, database: Store, manager: Manager) -> int:
    with database.session() as db:
        manager.fleet.require_here(get_session(db, session_id))
    return session_id


HereSession = Annotated[int, Depends(_here_session)]
"""A visible session (:data:`VisibleSession`) that runs on this server: 409 naming the
server its device is wired to otherwise (its loop is there, not here)."""
VisiblePatient = Annotated[int, Depends(_visible_patient)]
"""A patient's id in the path, of one of the caller's sites (404 otherwise, as unknown)."""


def _user_manager(scope: Scoped) -> Scope:
    if not scope.manages_users:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            detail=f"role {scope.principal.role!r} may not do this: it needs the admin right "
            "(the global admin, or a site's admin)",
        )
    return scope


UserManager = Annotated[Scope, Depends(_user_manager)]
"""The global admin or a site admin: manages users (a site admin, her sites' only)."""
