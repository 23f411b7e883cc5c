"""Logging in and out, passwords, stream tickets, and the admin's account actions.

A login never holds the database's write lock while argon2 runs: the user is read in a read
session, the password checked outside any transaction (at most a few at a time, see
:class:`~backend.throttle.LoginGuard`), and only a rehash is written, in a short transaction
of its own. An unknown user name costs one argon2 check too, against a hash of nothing, so
response times do not tell which names exist.

Revocation: every change here that must end a user's sessions raises their
``token_version`` and puts it into the server's :class:`~backend.accounts.AccountCache` at
once; open sockets of that user close with 4401 within a second.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request
from fastapi.security import OAuth2PasswordRequestForm
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from backend.accounts import AccountState
from backend.manager import ConflictError
from backend.schemas import Token, UserOut
from backend.security import Admin, CurrentUser, issue_token, oauth2_scheme, unauthorized
from backend.throttle import LoginGuard, lower_this_thread
from sessions.db import Database
from sessions.errors import NotFoundError
from sessions.models import User
from sessions.passwords import MIN_PASSWORD_LENGTH, hash_password, needs_rehash, verify_password
from sessions.repository import update_account

router = APIRouter(prefix="/api")
_DUMMY_HASH = hash_password("no such user: the same work as a real check")
UserId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A user's id")]


class PasswordIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    password: Annotated[str, Field(min_length=MIN_PASSWORD_LENGTH, max_length=256)]


class PasswordChangeIn(PasswordIn):
    current_password: Annotated[str, Field(min_length=1, max_length=256)]


class RoleIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    role: Annotated[str, Field(pattern=r"^(therapist|researcher|admin)$")]


class AccountOut(UserOut):
    disabled: bool


class TicketOut(BaseModel):
    ticket: str
    expires_in: int


def _database(request: Request) -> Database:
    return request.app.state.database


def _client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


@router.post("/auth/token", response_model=Token, tags=["auth"])
def login(request: Request, form: Annotated[OAuth2PasswordRequestForm, Depends()]) -> Token:
    """OAuth2 password flow: a bearer token for a user name and password (429 with
    ``Retry-After`` when the server is busy or this name or address keeps failing)."""
    lower_this_thread()  # a login flood must not take the event loop's CPU (the e-stop's)
    guard: LoginGuard = request.app.state.login_guard
    address = _client_address(request)
    guard.check_allowed(form.username, address)
    database = _database(request)
    with database.session() as db:  # a read: no write lock while argon2 runs
        user = db.scalar(select(User).where(User.username == form.username))
        found = (
            None
            if user is None
            else (user.id, user.username, user.role, user.password_hash, user.disabled)
        )
        version = user.token_version if user is not None else 0
    ok = guard.run(verify_password, form.password, found[3] if found else _DUMMY_HASH)
    if found is None or not ok or found[4]:
        guard.failed(form.username, address)
        raise unauthorized("wrong user name or password, or the account is disabled")
    guard.succeeded(form.username, address)
    user_id, username, role, stored, _ = found
    if needs_rehash(stored):
        with database.transaction() as db:  # short, after the check
            row = db.get(User, user_id)
            if row is not None:
                row.password_hash = hash_password(form.password)
    request.app.state.accounts.put(user_id, AccountState(version, False))
    settings = request.app.state.settings
    token = issue_token(
        request.app.state.secret_key, user_id, username, role, settings.token_expiry_s, version
    )
    return Token(
        access_token=token, expires_in=int(settings.token_expiry_s), username=username, role=role
    )


def _revoke(
    request: Request,
    user_id: int,
    *,
    disabled: bool | None = None,
    password: str | None = None,
    role: str | None = None,
) -> User:
    """Change a user (or nothing) and revoke all their tokens, in force here at once."""
    with _database(request).transaction() as db:
        user = db.get(User, user_id)
        if user is None:
            raise NotFoundError(f"user {user_id} does not exist")
        update_account(db, user, disabled=disabled, password=password, role=role)
        request.app.state.accounts.put(
            user.id, AccountState(user.token_version, bool(user.disabled))
        )
        db.expunge(user)
        return user


@router.post("/auth/logout", status_code=204, tags=["auth"])
def logout(request: Request, principal: CurrentUser) -> None:
    """End every session of the caller: all their tokens (every device) stop working."""
    _revoke(request, principal.user_id)


@router.post("/auth/password", status_code=204, tags=["auth"])
def change_own_password(request: Request, body: PasswordChangeIn, principal: CurrentUser) -> None:
    """Change one's own password (the current one is asked for); every token ends."""
    with _database(request).session() as db:
        user = db.get(User, principal.user_id)
        stored = user.password_hash if user is not None else _DUMMY_HASH
    ok = request.app.state.login_guard.run(verify_password, body.current_password, stored)
    if not ok:
        raise unauthorized("current_password: wrong password")
    _revoke(request, principal.user_id, password=body.password)


@router.post("/stream-tickets", response_model=TicketOut, tags=["auth"])
def stream_ticket(
    request: Request, _: CurrentUser, token: Annotated[str | None, Depends(oauth2_scheme)]
) -> TicketOut:
    """A single-use ticket, valid for 30 s, to open a telemetry socket with
    (``?ticket=…`` instead of the bearer token, which then never appears in a URL)."""
    assert token is not None  # CurrentUser has checked it
    try:
        ticket = request.app.state.tickets.issue(token)
    except OverflowError as err:
        raise ConflictError(str(err)) from err
    return TicketOut(ticket=ticket, expires_in=int(request.app.state.tickets.ttl_s))


# -- the admin's account actions ------------------------------------------------------------


def _account_out(user: User) -> AccountOut:
    return AccountOut(
        id=user.id,
        username=user.username,
        role=user.role,
        created_at=user.created_at,
        disabled=bool(user.disabled),
    )


@router.get("/users/accounts", response_model=list[AccountOut], tags=["users"])
def list_accounts(request: Request, _: Admin) -> list[AccountOut]:
    """Every user with whether the account is disabled."""
    with _database(request).session() as db:
        return [_account_out(u) for u in db.scalars(select(User).order_by(User.id))]


@router.post("/users/{user_id}/disable", response_model=AccountOut, tags=["users"])
def disable_user(request: Request, user_id: UserId, principal: Admin) -> AccountOut:
    """Disable an account: it cannot log in, and its tokens and sockets end at once."""
    if user_id == principal.user_id:
        raise ConflictError("an admin cannot disable their own account")
    return _account_out(_revoke(request, user_id, disabled=True))


@router.post("/users/{user_id}/enable", response_model=AccountOut, tags=["users"])
def enable_user(request: Request, user_id: UserId, _: Admin) -> AccountOut:
    return _account_out(_revoke(request, user_id, disabled=False))


@router.put("/users/{user_id}/password", response_model=AccountOut, tags=["users"])
def reset_password(request: Request, user_id: UserId, body: PasswordIn, _: Admin) -> AccountOut:
    """Set a user's password (they must log in again everywhere)."""
    return _account_out(_revoke(request, user_id, password=body.password))


@router.put("/users/{user_id}/role", response_model=AccountOut, tags=["users"])
def change_role(request: Request, user_id: UserId, body: RoleIn, principal: Admin) -> AccountOut:
    """Change a user's role (their tokens end: the role is part of every token)."""
    if user_id == principal.user_id and body.role != "admin":
        raise ConflictError("an admin cannot take away their own admin role")
    return _account_out(_revoke(request, user_id, role=body.role))
