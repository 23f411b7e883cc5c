"""Sites and who is a member of which: add and list sites, set a user's memberships, and the
site a new user or patient lands in when none is named.

A membership says what it adds in its site (:data:`sessions.models.SITE_ROLES`): nothing
beyond the account's role (``member``), the therapist's view of notes for a researcher
(``therapist``), or the management of the site's users and audit log (``admin``). What a
user may see follows from these rows; :mod:`backend.scope` applies it to every request.

Like :mod:`sessions.repository`, every function takes an ORM session and leaves committing
to the caller.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from sessions.errors import NotFoundError, StoreConfigError
from sessions.models import SITE_ROLES, Site, SiteMember, User

SITE_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def create_site(db: Session, name: str) -> Site:
    """Add a site.

    Raises:
        StoreConfigError: a malformed name or one already taken.
    """
    if not SITE_NAME_PATTERN.match(name):
        raise StoreConfigError(f"site.name = {name!r}: 1-64 letters, digits or _ . -")
    if db.scalar(select(Site.id).where(Site.name == name)) is not None:
        raise StoreConfigError(f"site.name = {name!r}: already taken")
    site = Site(name=name)
    db.add(site)
    db.flush()
    return site


def list_sites(db: Session, ids: Iterable[int] | None = None) -> list[Site]:
    """Sites by name (only ``ids`` when given)."""
    stmt = select(Site).order_by(Site.name)
    if ids is not None:
        stmt = stmt.where(Site.id.in_(list(ids)))
    return list(db.scalars(stmt))


def get_site(db: Session, name: str, field: str = "site") -> Site:
    """The site called ``name``.

    Raises:
        NotFoundError: no such site (the message names ``field``).
    """
    site = db.scalar(select(Site).where(Site.name == name))
    if site is None:
        known = ", ".join(s.name for s in list_sites(db)) or "none"
        raise NotFoundError(f"{field} = {name!r}: no such site (sites: {known})")
    return site


def memberships(db: Session, user_id: int) -> dict[str, str]:
    """The user's sites by name, each with the membership's role."""
    rows = db.execute(
        select(Site.name, SiteMember.role)
        .join(SiteMember, SiteMember.site_id == Site.id)
        .where(SiteMember.user_id == user_id)
        .order_by(Site.name)
    )
    return {name: role for name, role in rows}


def site_members(db: Session, site_ids: Iterable[int]) -> set[int]:
    """The ids of the users who are members of any of ``site_ids``."""
    ids = list(site_ids)
    return set(db.scalars(select(SiteMember.user_id).where(SiteMember.site_id.in_(ids))))


def set_memberships(db: Session, user: User, sites: Mapping[str, str]) -> dict[str, str]:
    """Make ``sites`` (name → membership role) the user's memberships exactly.

    Returns:
        The memberships before the change (name → role), for the audit.

    Raises:
        NotFoundError: an unknown site.
        StoreConfigError: an unknown membership role.
    """
    before = memberships(db, user.id)
    wanted: dict[int, str] = {}
    for name, role in sites.items():
        if role not in SITE_ROLES:
            raise StoreConfigError(
                f"sites.{name} = {role!r}: allowed values are {', '.join(SITE_ROLES)}"
            )
        wanted[get_site(db, name, "sites").id] = role
    db.execute(delete(SiteMember).where(SiteMember.user_id == user.id))
    db.add_all(SiteMember(user_id=user.id, site_id=sid, role=r) for sid, r in wanted.items())
    db.flush()
    return before


def default_site(db: Session, candidates: Iterable[str] | None = None, field: str = "site") -> Site:
    """The site meant when none is named: the only one of ``candidates`` (a creator's sites),
    or the only site of the store when there are no candidates.

    Raises:
        StoreConfigError: none or several to choose from (the message names ``field``).
    """
    names = sorted(candidates) if candidates is not None else [s.name for s in list_sites(db)]
    if len(names) == 1:
        return get_site(db, names[0], field)
    if not names:
        raise StoreConfigError(f"{field}: no site to put it in; add one (exotutor sites add)")
    raise StoreConfigError(f"{field}: required, one of {', '.join(names)}")
