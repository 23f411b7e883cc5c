"""The dependencies the routers share, as ``Annotated`` types a handler names in its signature.

The store (the database, a write transaction, or a read session), the session manager, the
settings, the account cache, a session's id in the path, and the caller holding the right a route needs (checked
by :mod:`backend.security`). Each reads what :func:`backend.app.create_app` put on
``app.state``; none adds a parameter to the OpenAPI schema besides the path's id.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session

from backend.accounts import AccountCache
from backend.manager import SessionManager
from backend.security import Principal, current_principal, require, signed_principal
from backend.settings import Settings
from sessions.db import Database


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
