"""User accounts: list, add, disable, enable, set a password, change a role, set the sites.

The global admin manages every account; a site's admin (a membership ``admin``,
:mod:`sessions.sites`) manages the accounts of her sites only: she sees their members,
adds users to her sites, and changes memberships of her sites; an account outside them, or a
global admin's, answers 404 to her.

Every change that must end a user's sessions goes through :func:`backend.accounts.revoke`:
their tokens stop working at once and their open sockets close within a second. Every change
is audited (who, what, when: :data:`backend.audit.ACCOUNT_ACTIONS`), in the change's own
transaction. A membership change needs no revocation: the caller's sites are read on every
request (:mod:`backend.scope`).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Path
from pydantic import Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.accounts import revoke
from backend.audit import record
from backend.deps import DB, Accounts, ReadDB, Store, UserManager
from backend.errors import ConflictError
from backend.plans import ForbiddenError
from backend.schemas import AccountOut, MembershipIn, PasswordIn, RoleIn, UserIn, UserOut
from backend.scope import Scope
from controller.errors import ConfigError
from sessions.errors import NotFoundError
from sessions.models import Site, User
from sessions.repository import create_user
from sessions.sites import default_site, memberships, set_memberships, site_members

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


def _user_out(db: Session, u: User) -> UserOut:
    return UserOut(
        id=u.id,
        username=u.username,
        role=u.role,
        created_at=u.created_at,
        sites=memberships(db, u.id),
    )


def _managed_ids(db: Session, scope: Scope) -> set[int] | None:
    """The users the caller manages (None: everyone, the global admin)."""
    if scope.admin_sites is None:
        return None
    ids = site_members(db, scope.admin_sites)
    admins = set(db.scalars(select(User.id).where(User.role == "admin")))
    return ids - admins


def _managed(db: Session, scope: Scope, user_id: int) -> User:
    """A user the caller manages (404 otherwise: other sites' accounts are not revealed)."""
    managed = _managed_ids(db, scope)
    user = db.get(User, user_id)
    if user is None or (managed is not None and user_id not in managed):
        raise NotFoundError(f"user {user_id} does not exist")
    return user


def _own_sites(db: Session, scope: Scope) -> list[str]:
    """The names of the sites the caller administers (every site: the global admin)."""
    stmt = select(Site.name).order_by(Site.name)
    if scope.admin_sites is not None:
        stmt = stmt.where(Site.id.in_(sorted(scope.admin_sites)))
    return list(db.scalars(stmt))


def _check_sites(db: Session, scope: Scope, names: set[str]) -> None:
    """Raises ConfigError (422 naming ``sites``) for a site the caller does not administer
    (for a site admin, one elsewhere reads as unknown)."""
    mine = set(_own_sites(db, scope))
    for name in sorted(names - mine):
        listed = ", ".join(sorted(mine)) or "none"
        raise ConfigError(f"sites = {name!r}: not one of the sites you administer ({listed})")


def _check_role(scope: Scope, role: str) -> None:
    if role == "admin" and scope.admin_sites is not None:
        raise ForbiddenError("role = 'admin': only the global admin may give the admin role")


@router.get("/users", response_model=list[UserOut])
def list_users(scope: UserManager, db: ReadDB) -> list[UserOut]:
    managed = _managed_ids(db, scope)
    stmt = select(User).order_by(User.id)
    if managed is not None:
        stmt = stmt.where(User.id.in_(sorted(managed)))
    return [_user_out(db, u) for u in db.scalars(stmt)]


@router.post("/users", response_model=UserOut, status_code=201)
def add_user(body: UserIn, scope: UserManager, db: DB) -> UserOut:
    _check_role(scope, body.role)
    if body.sites is None:
        own = None if scope.admin_sites is None else _own_sites(db, scope)
        sites = [default_site(db, own, field="sites").name]
    else:
        sites = list(dict.fromkeys(body.sites))
        _check_sites(db, scope, set(sites))
    if db.scalar(select(User.id).where(User.username == body.username)) is not None:
        raise ConflictError(f"user.username = {body.username!r}: already taken")
    u = create_user(db, body.username, body.role, body.password, dict.fromkeys(sites, "member"))
    actor = scope.principal.username
    details = {"user_id": u.id, "role": u.role, "sites": sites}
    record(db, actor, "user_add", f"user {u.username}", details)
    return _user_out(db, u)


@router.get("/users/accounts", response_model=list[AccountOut])
def list_accounts(scope: UserManager, database: Store) -> list[AccountOut]:
    """Every user (that the caller manages) with whether the account is disabled."""
    with database.session() as db:
        managed = _managed_ids(db, scope)
        stmt = select(User).order_by(User.id)
        if managed is not None:
            stmt = stmt.where(User.id.in_(sorted(managed)))
        return [_account_out(u) for u in db.scalars(stmt)]


def _check_managed(database: Store, scope: Scope, user_id: int) -> None:
    with database.session() as db:
        _managed(db, scope, user_id)


@router.post("/users/{user_id}/disable", response_model=AccountOut)
def disable_user(
    user_id: UserId, scope: UserManager, database: Store, accounts: Accounts
) -> AccountOut:
    """Disable an account: it cannot log in, and its tokens and sockets end at once."""
    _check_managed(database, scope, user_id)
    if user_id == scope.principal.user_id:
        raise ConflictError("an admin cannot disable their own account")
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            disabled=True,
            actor=scope.principal.username,
            action="user_disable",
        )
    )


@router.post("/users/{user_id}/enable", response_model=AccountOut)
def enable_user(
    user_id: UserId, scope: UserManager, database: Store, accounts: Accounts
) -> AccountOut:
    _check_managed(database, scope, user_id)
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            disabled=False,
            actor=scope.principal.username,
            action="user_enable",
        )
    )


@router.put("/users/{user_id}/password", response_model=AccountOut)
def reset_password(
    user_id: UserId, body: PasswordIn, scope: UserManager, database: Store, accounts: Accounts
) -> AccountOut:
    """Set a user's password (they must log in again everywhere)."""
    _check_managed(database, scope, user_id)
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            password=body.password,
            actor=scope.principal.username,
            action="user_password",
        )
    )


@router.put("/users/{user_id}/role", response_model=AccountOut)
def change_role(
    user_id: UserId, body: RoleIn, scope: UserManager, database: Store, accounts: Accounts
) -> AccountOut:
    """Change a user's role (their tokens end: the role is part of every token)."""
    _check_managed(database, scope, user_id)
    _check_role(scope, body.role)
    if user_id == scope.principal.user_id and body.role != "admin":
        raise ConflictError("an admin cannot take away their own admin role")
    return _account_out(
        revoke(
            database,
            accounts,
            user_id,
            role=body.role,
            actor=scope.principal.username,
            action="user_role",
        )
    )


@router.put("/users/{user_id}/sites", response_model=UserOut)
def set_user_sites(
    user_id: UserId,
    scope: UserManager,
    db: DB,
    body: Annotated[
        list[Annotated[str, Field(min_length=1, max_length=64)] | MembershipIn],
        Body(
            examples=[["default", {"site": "ward-b", "role": "admin"}]],
            description="The user's sites: names (membership ``member``) or {site, role} "
            "with role member, therapist (a researcher reads notes there) or admin (manages "
            "the site's users). A site admin changes her own sites' memberships only; the "
            "user's other memberships stay.",
        ),
    ],
) -> UserOut:
    """Set a user's sites (what they may see: :mod:`backend.scope`), audited."""
    user = _managed(db, scope, user_id)
    wanted: dict[str, str] = {}
    for entry in body:
        if isinstance(entry, MembershipIn):
            wanted[entry.site] = entry.role
        else:
            wanted[entry] = "member"
    _check_sites(db, scope, set(wanted))
    before = memberships(db, user.id)
    if scope.admin_sites is not None:  # a site admin: the user's other sites stay as they are
        mine = set(_own_sites(db, scope))
        wanted = {n: r for n, r in before.items() if n not in mine} | wanted
    set_memberships(db, user, wanted)
    record(
        db,
        scope.principal.username,
        "user_sites",
        f"user {user.username}",
        {"user_id": user.id, "from": before, "to": wanted},
    )
    return _user_out(db, user)
