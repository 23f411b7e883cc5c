"""Devices: add and list a site's exoskeletons, find one by name, and the device a new
session lands on when none is named.

What a device's plant and limits mean to a loop is the server's business
(:mod:`backend.devices`); here they are rows. Like :mod:`sessions.repository`, every function
takes an ORM session and leaves committing to the caller.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from sessions.errors import NotFoundError, StoreConfigError
from sessions.models import DEVICE_PLANTS, Device, Site, TherapySession
from sessions.state import ACTIVE_STATES

DEVICE_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def create_device(
    db: Session,
    name: str,
    site: Site,
    plant: str,
    *,
    interface: str | None = None,
    channel: str | None = None,
    node_ids: Mapping[str, int] | None = None,
    limits: Mapping[str, Any] | None = None,
    owner_host: str | None = None,
) -> Device:
    """Add a device to ``site``.

    Raises:
        StoreConfigError: a malformed or taken name, or an unknown plant.
    """
    if not DEVICE_NAME_PATTERN.match(name):
        raise StoreConfigError(f"device.name = {name!r}: 1-64 letters, digits or _ . -")
    if db.scalar(select(Device.id).where(Device.name == name)) is not None:
        raise StoreConfigError(f"device.name = {name!r}: already taken")
    if plant not in DEVICE_PLANTS:
        raise StoreConfigError(f"device.plant = {plant!r}: one of {', '.join(DEVICE_PLANTS)}")
    device = Device(
        name=name,
        site_id=site.id,
        plant=plant,
        interface=interface,
        channel=channel,
        node_ids=dict(node_ids or {}),
        limits=dict(limits or {}),
        owner_host=owner_host,
    )
    db.add(device)
    db.flush()
    return device


def list_devices(db: Session, site_ids: Iterable[int] | None = None) -> list[Device]:
    """Devices by name (only those of ``site_ids`` when given)."""
    stmt = select(Device).order_by(Device.name)
    if site_ids is not None:
        stmt = stmt.where(Device.site_id.in_(list(site_ids)))
    return list(db.scalars(stmt))


def live_session_on(db: Session, device_id: int) -> int | None:
    """The newest session on the device that is starting, running or paused, as stored
    (what another server of the database shows of a device it does not run)."""
    return db.scalar(
        select(TherapySession.id)
        .where(
            TherapySession.device_id == device_id,
            TherapySession.state.in_([s.value for s in ACTIVE_STATES]),
        )
        .order_by(TherapySession.id.desc())
        .limit(1)
    )


def get_device(db: Session, name: str, field: str = "device") -> Device:
    """The device called ``name``.

    Raises:
        NotFoundError: no such device (the message names ``field``).
    """
    device = db.scalar(select(Device).where(Device.name == name))
    if device is None:
        raise NotFoundError(f"{field} = {name!r}: no such device")
    return device


def device_for_session(db: Session, site_id: int, name: str | None) -> Device:
    """The device a new session of a patient of ``site_id`` runs on: ``name``, or the site's
    only device.

    Raises:
        StoreConfigError: the name is unknown or of another site, or none is named and the
            site has none or several (the message names the field ``device``).
    """
    ours = list_devices(db, [site_id])
    if name is None:
        if len(ours) == 1:
            return ours[0]
        listed = ", ".join(d.name for d in ours) or "none"
        raise StoreConfigError(
            f"device: the patient's site has {len(ours)} devices ({listed}): name one"
        )
    for device in ours:
        if device.name == name:
            return device
    listed = ", ".join(d.name for d in ours) or "none"
    raise StoreConfigError(
        f"device = {name!r}: no such device at the patient's site (its devices: {listed})"
    )
