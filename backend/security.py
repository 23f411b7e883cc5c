"""Login tokens and roles: who may do what through the API.

A token is a JWT (HS256, signed with the server's secret key) carrying the user name, the
role, the user's token version (a logout, a password change or a disable raises it: see
:mod:`backend.accounts`) and an expiry. Roles nest by what they may change, not by rank:

* ``therapist``: patients, sessions, presets, α and β within clinical bounds, e-stop reset;
* ``researcher``: everything a therapist may, plus every controller parameter and the full
  α/β range;
* ``admin``: users, and everything else (a clinic's technician).

Any authenticated user may press the e-stop.

A login never holds the database's write lock while argon2 runs: the user is read in a read
session, the password checked outside any transaction (at most a few at a time, see
:class:`~backend.throttle.LoginGuard`), and only a rehash is written, in a short transaction
of its own. An unknown user name costs one argon2 check too, against a hash of nothing, so
response times do not tell which names exist.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import jwt
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy import select

from backend.accounts import AccountCache, AccountState
from backend.throttle import LoginGuard, RateLimitError
from sessions.db import Database
from sessions.models import User
from sessions.passwords import hash_password, needs_rehash, verify_password

ALGORITHM = "HS256"
ROLE_RIGHTS: dict[str, frozenset[str]] = {
    "therapist": frozenset({"therapist"}),
    "researcher": frozenset({"therapist", "researcher"}),
    "admin": frozenset({"therapist", "researcher", "admin"}),
}
"""The rights each role holds (a right is named after the role that introduces it)."""

oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/auth/token", auto_error=False)
_DUMMY_HASH = hash_password("no such user: the same work as a real check")


@dataclass(frozen=True, slots=True)
class Principal:
    """The authenticated caller of one request."""

    user_id: int
    username: str
    role: str
    token_version: int = 0

    def may(self, right: str) -> bool:
        return right in ROLE_RIGHTS.get(self.role, frozenset())


def issue_token(
    secret: str, user_id: int, username: str, role: str, expiry_s: float, version: int = 0
) -> str:
    """A signed token for the user, valid for ``expiry_s`` seconds or until revoked."""
    now = int(time.time())
    claims = {
        "sub": username,
        "uid": user_id,
        "role": role,
        "ver": version,
        "iat": now,
        "exp": now + int(expiry_s),
    }
    return jwt.encode(claims, secret, algorithm=ALGORITHM)


def read_token(secret: str, token: str) -> Principal:
    """The caller a token names.

    Raises:
        HTTPException: 401 for a missing, malformed, forged or expired token.
    """
    try:
        claims = jwt.decode(token, secret, algorithms=[ALGORITHM], options={"require": ["exp"]})
        principal = Principal(
            int(claims["uid"]),
            str(claims["sub"]),
            str(claims["role"]),
            int(claims.get("ver", 0)),
        )
    except (jwt.PyJWTError, KeyError, TypeError, ValueError) as err:
        raise unauthorized(f"invalid token: {err}") from None
    if principal.role not in ROLE_RIGHTS:
        raise unauthorized(f"invalid token: unknown role {principal.role!r}")
    return principal


def unauthorized(detail: str) -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=detail, headers={"WWW-Authenticate": "Bearer"}
    )


def check_account(request: Request, principal: Principal) -> Principal:
    """401 for a token of a disabled account or one revoked since it was issued."""
    state = request.app.state.accounts.state(principal.user_id)
    if state is None or state.disabled:
        raise unauthorized("this account is disabled or no longer exists")
    if state.token_version != principal.token_version:
        raise unauthorized("this token was revoked (logout, password change or disable)")
    return principal


def _bearer(request: Request, token: str | None) -> Principal:
    if not token:
        raise unauthorized("not authenticated: send 'Authorization: Bearer <token>'")
    return read_token(request.app.state.secret_key, token)


def current_principal(
    request: Request, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> Principal:
    """The caller of this request (FastAPI dependency); 401 without a valid token."""
    return check_account(request, _bearer(request, token))


async def signed_principal(
    request: Request, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> Principal:
    """The caller by signature and expiry alone (no database): for the e-stop only."""
    return _bearer(request, token)


def require(right: str) -> Callable[[Principal], Principal]:
    """A dependency that lets through callers holding ``right`` (403 for the others)."""

    def dependency(principal: Annotated[Principal, Depends(current_principal)]) -> Principal:
        if not principal.may(right):
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                detail=f"role {principal.role!r} may not do this: it needs the {right} right",
            )
        return principal

    return dependency


def client_address(request: Request) -> str:
    """Who is asking, as far as the connection tells (what a login is throttled by): the
    peer's address, or behind ``--behind-proxy`` the address that proxy forwarded (uvicorn
    believes forwarded headers from the named proxy only)."""
    return request.client.host if request.client else "unknown"


def authenticate(
    database: Database,
    guard: LoginGuard,
    accounts: AccountCache,
    username: str,
    password: str,
    address: str,
) -> Principal:
    """The user a name and password stand for, in force in ``accounts`` from now on.

    Raises:
        RateLimitError: the server is busy, or this (name, address) or this address keeps
            failing (429); failures for a name from elsewhere never refuse it here.
        HTTPException: 401 for a wrong name or password, or a disabled account.
    """
    from backend.audit import report_attack

    try:
        guard.check_allowed(username, address)  # this (name, address) or address in back-off
    except RateLimitError:
        attack = guard.refused(username, address)
        if attack is not None:  # reported, never locked
            report_attack(database, attack, address)
        raise
    with database.session() as db:  # a read: no write lock while argon2 runs
        user = db.scalar(select(User).where(User.username == username))
        found = (
            None
            if user is None
            else (user.id, user.username, user.role, user.password_hash, user.disabled)
        )
        version = user.token_version if user is not None else 0
    ok = guard.run(verify_password, password, found[3] if found else _DUMMY_HASH, address=address)
    if found is None or not ok or found[4]:
        attack = guard.failed(username, address)
        if attack is not None:
            report_attack(database, attack, address)
        raise unauthorized("wrong user name or password, or the account is disabled")
    guard.succeeded(username, address)
    user_id, name, role, stored, _ = found
    if needs_rehash(stored):
        with database.transaction() as db:  # short, after the check
            row = db.get(User, user_id)
            if row is not None:
                row.password_hash = hash_password(password)
    accounts.put(user_id, AccountState(version, False))
    return Principal(user_id, name, role, version)


def check_own_password(database: Database, guard: LoginGuard, user_id: int, password: str) -> None:
    """Whether ``password`` is the user's, at a login's cost whether or not the user exists.

    Raises:
        HTTPException: 401 for a wrong password.
    """
    with database.session() as db:
        user = db.get(User, user_id)
        stored = user.password_hash if user is not None else _DUMMY_HASH
    if not guard.run(verify_password, password, stored, address=f"user {user_id}"):
        raise unauthorized("current_password: wrong password")
