"""Logging in and out, one's own password, stream tickets, and who one is.

Revocation: a logout or a password change raises the caller's ``token_version`` and puts it
into the server's :class:`~backend.accounts.AccountCache` at once (:func:`backend.accounts.revoke`);
open sockets of that user close with 4401 within a second.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.security import OAuth2PasswordRequestForm

from backend.accounts import revoke
from backend.deps import Accounts, AppSettings, CurrentUser, Store
from backend.errors import ConflictError
from backend.schemas import Me, PasswordChangeIn, TicketOut, Token
from backend.security import (
    authenticate,
    check_own_password,
    client_address,
    issue_token,
    oauth2_scheme,
)
from backend.throttle import lower_this_thread

router = APIRouter(prefix="/api", tags=["auth"])


@router.post("/auth/token", response_model=Token)
def login(
    request: Request,
    form: Annotated[OAuth2PasswordRequestForm, Depends()],
    database: Store,
    accounts: Accounts,
    settings: AppSettings,
) -> Token:
    """OAuth2 password flow: a bearer token for a user name and password (429 with
    ``Retry-After`` when the server is busy or this name or address keeps failing)."""
    lower_this_thread()  # a login flood must not take the event loop's CPU (the e-stop's)
    user = authenticate(
        database,
        request.app.state.login_guard,
        accounts,
        form.username,
        form.password,
        client_address(request),
    )
    token = issue_token(
        request.app.state.secret_key,
        user.user_id,
        user.username,
        user.role,
        settings.token_expiry_s,
        user.token_version,
    )
    return Token(
        access_token=token,
        expires_in=int(settings.token_expiry_s),
        username=user.username,
        role=user.role,
    )


@router.post("/auth/logout", status_code=204)
def logout(principal: CurrentUser, database: Store, accounts: Accounts) -> None:
    """End every session of the caller: all their tokens (every device) stop working."""
    revoke(database, accounts, principal.user_id)


@router.post("/auth/password", status_code=204)
def change_own_password(
    request: Request,
    body: PasswordChangeIn,
    principal: CurrentUser,
    database: Store,
    accounts: Accounts,
) -> None:
    """Change one's own password (the current one is asked for); every token ends."""
    check_own_password(
        database, request.app.state.login_guard, principal.user_id, body.current_password
    )
    revoke(
        database,
        accounts,
        principal.user_id,
        password=body.password,
        actor=principal.username,
        action="password_change",
    )


@router.get("/auth/me", response_model=Me)
def me(principal: CurrentUser, database: Store) -> Me:
    """Who one is: the role and one's sites (each with what the membership adds)."""
    from sessions.sites import memberships

    with database.session() as db:
        sites = memberships(db, principal.user_id)
    return Me(username=principal.username, role=principal.role, sites=sites)


@router.post("/stream-tickets", response_model=TicketOut)
def stream_ticket(
    request: Request,
    principal: CurrentUser,
    token: Annotated[str | None, Depends(oauth2_scheme)],
) -> TicketOut:
    """A single-use ticket, valid for 30 s, to open a telemetry socket with
    (``?ticket=…`` instead of the bearer token, which then never appears in a URL). A user
    holds at most 64 unused ones (429 with ``Retry-After`` beyond; nobody else is refused)."""
    assert token is not None  # CurrentUser has checked it
    try:
        ticket = request.app.state.tickets.issue(token, owner=str(principal.user_id))
    except OverflowError as err:
        raise ConflictError(str(err)) from err
    return TicketOut(ticket=ticket, expires_in=int(request.app.state.tickets.ttl_s))
