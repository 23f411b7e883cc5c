"""Sites: the global admin lists and adds them; a site's admin lists her own.

A site bounds what its members see (:mod:`backend.scope`); who is a member of which is set
per user (``PUT /api/users/{id}/sites``, :mod:`backend.routes.users`). Adding a site is
audited (``site_add``).
"""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.audit import record
from backend.deps import DB, Admin, ReadDB, UserManager
from backend.schemas import SiteIn, SiteOut
from sessions.models import Patient, Site, SiteMember
from sessions.sites import create_site, list_sites

router = APIRouter(prefix="/api", tags=["sites"])


def _site_out(db: Session, site: Site) -> SiteOut:
    members = db.scalar(select(func.count()).where(SiteMember.site_id == site.id)) or 0
    patients = db.scalar(select(func.count()).where(Patient.site_id == site.id)) or 0
    return SiteOut(
        id=site.id,
        name=site.name,
        created_at=site.created_at,
        members=int(members),
        patients=int(patients),
    )


@router.get("/sites", response_model=list[SiteOut])
def get_sites(scope: UserManager, db: ReadDB) -> list[SiteOut]:
    """Every site (the global admin) or the sites one administers, with their counts."""
    return [_site_out(db, s) for s in list_sites(db, scope.admin_sites)]


@router.post("/sites", response_model=SiteOut, status_code=201)
def add_site(body: SiteIn, principal: Admin, db: DB) -> SiteOut:
    """Add a site (422 naming ``site.name`` when taken)."""
    site = create_site(db, body.name)
    record(db, principal.username, "site_add", f"site {site.name}", {"site_id": site.id})
    return _site_out(db, site)
