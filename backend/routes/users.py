"""User accounts, the admin's: list, add, disable, enable, set a password, change a role.

Every change that must end a user's sessions goes through :func:`backend.accounts.revoke`:
their tokens stop working at once and their open sockets close within a second. Every change
is audited (who, what, when: :data:`backend.audit.ACCOUNT_ACTIONS`), in the change's own
transaction.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path
from sqlalchemy import select

from backend.accounts import revoke
from backend.audit import record
from backend.deps import DB, Accounts, Admin, ReadDB, Store
from backend.errors import ConflictError
from backend.schemas import AccountOut, PasswordIn, RoleIn, UserIn, UserOut
from sessions.models import User
from sessions.repository import create_user

router = APIRouter(prefix="/api", tags=["users"])
UserId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A user's id")]


def _account_out(user: User) -> AccountOut:
    return AccountOut(
        id=user.id,
        username=user.username,
        role=user.role,
        created_at=user.created_at,
        disabled=bool(user.disabled),
    )


@router.get("/users", response_model=list[UserOut])
def list_users(_: Admin, db: ReadDB) -> list[UserOut]:
    return [
        UserOut(id=u.id, username=u.username, role=u.role, created_at=u.created_at)
        for u in db.scalars(select(User).order_by(User.id))
    ]


@router.post("/users", response_model=UserOut, status_code=201)
def add_user(body: UserIn, principal: Admin, db: DB) -> UserOut:
    if db.scalar(select(User.id).where(User.username == body.username)) is not None:
        raise ConflictError(f"user.username = {body.username!r}: already taken")
    u = create_user(db, body.username, body.role, body.password)
    record(
        db, principal.username, "user_add", f"user {u.username}", {"user_id": u.id, "role": u.role}
    )
    return UserOut(id=u.id, username=u.username, role=u.role, created_at=u.created_at)


@router.get("/users/accounts", response_model=list[AccountOut])
def list_accounts(_: Admin, database: Store) -> list[AccountOut]:
    """Every user with whether the account is disabled."""
    with database.session() as db:
        return [_account_out(u) for u in db.scalars(select(User).order_by(User.id))]


@router.post("/users/{user_id}/disable", response_model=AccountOut)
def disable_user(
    user_id: UserId, principal: Admin, database: Store, accounts: Accounts
) -> AccountOut:
    """Disable an account: it cannot log in, and its tokens and sockets end at once."""
    if user_id == principal.user_id:
        raise ConflictError("an admin cannot disable their own account")
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            disabled=True,
            actor=principal.username,
            action="user_disable",
        )
    )


@router.post("/users/{user_id}/enable", response_model=AccountOut)
def enable_user(
    user_id: UserId, principal: Admin, database: Store, accounts: Accounts
) -> AccountOut:
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            disabled=False,
            actor=principal.username,
            action="user_enable",
        )
    )


@router.put("/users/{user_id}/password", response_model=AccountOut)
def reset_password(
    user_id: UserId, body: PasswordIn, principal: Admin, database: Store, accounts: Accounts
) -> AccountOut:
    """Set a user's password (they must log in again everywhere)."""
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            password=body.password,
            actor=principal.username,
            action="user_password",
        )
    )


@router.put("/users/{user_id}/role", response_model=AccountOut)
def change_role(
    user_id: UserId, body: RoleIn, principal: Admin, database: Store, accounts: Accounts
) -> AccountOut:
    """Change a user's role (their tokens end: the role is part of every token)."""
    if user_id == principal.user_id and body.role != "admin":
        raise ConflictError("an admin cannot take away their own admin role")
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            role=body.role,
            actor=principal.username,
            action="user_role",
        )
    )
