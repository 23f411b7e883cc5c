"""A device's own configuration: the server's settings with the device's plant, CAN wiring
and installation limits put in, so everything downstream of the settings (the session plan,
:class:`backend.limits.InstallationLimits`, the CAN plant's options) reads the device's
values and no second path exists for them.

A limit is named as the server's setting is (``velocity_limit_rad_s``, ``torque_limit_nm``
…; ``torque_limit_nm.knee`` for one joint's torque) and validated by the settings' own rules.
The device ``default``, created at the server's first start, takes the installation's
settings as its own, so an upgraded one-device server behaves as before.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

from pydantic import ValidationError

from backend.limits import DEFAULT_TORQUE_LIMIT_NM
from backend.settings import Settings
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from sessions.db import Database
from sessions.models import DEFAULT_DEVICE, DEFAULT_SITE, Device, Site
from sessions.sites import list_sites

LIMIT_KEYS = (
    "torque_limit_nm",
    "velocity_limit_rad_s",
    "stiffness_max_nm_per_rad",
    "stale_ms",
    "rom_warn_margin_deg",
    "rom_stop_margin_deg",
    "torque_envelope_growth_nm_per_s",
    "stiffness_growth_nm_per_rad_s",
)
"""The server settings a device may set for itself (its installation limits)."""


def parse_limits(entries: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` entries (``torque_limit_nm.JOINT=N`` for one joint) as a limits mapping.

    Raises:
        ConfigError: a malformed entry, an unknown key or joint, or a value that is no number.
    """
    limits: dict[str, Any] = {}
    for entry in entries:
        key, sep, text = entry.partition("=")
        key, _, joint = key.strip().partition(".")
        if not sep or key not in LIMIT_KEYS:
            raise ConfigError(
                f"--limit {entry!r}: KEY=VALUE with KEY one of {', '.join(LIMIT_KEYS)} "
                "(torque_limit_nm.JOINT=N for one joint)"
            )
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"--limit {entry!r}: {text!r} is no number") from None
        if key == "torque_limit_nm":
            if joint not in JOINTS:
                raise ConfigError(
                    f"--limit {entry!r}: torque_limit_nm.JOINT, JOINT one of {JOINTS}"
                )
            limits.setdefault(key, {})[joint] = value
        elif joint:
            raise ConfigError(f"--limit {entry!r}: only torque_limit_nm is per joint")
        else:
            limits[key] = value
    return limits


def parse_node_ids(entries: Iterable[str]) -> dict[str, int]:
    """``JOINT=N`` entries as node ids per joint.

    Raises:
        ConfigError: a malformed entry or an unknown joint.
    """
    ids: dict[str, int] = {}
    for entry in entries:
        joint, sep, text = entry.partition("=")
        if not sep or joint not in JOINTS or not text.strip().isdigit():
            raise ConfigError(f"--node-id {entry!r}: JOINT=N with JOINT one of {JOINTS}")
        ids[joint] = int(text)
    return ids


def settings_with(settings: Settings, overrides: Mapping[str, Any]) -> Settings:
    """``settings`` with ``overrides``, checked by the settings' own rules.

    Raises:
        ConfigError: naming the field and what it accepts.
    """
    try:
        return Settings.model_validate({**settings.model_dump(), **overrides})
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"device {where}: {first['msg']}") from None


def device_settings(settings: Settings, device: Device) -> Settings:
    """The server's settings as ``device`` runs them: its plant, wiring and limits."""
    overrides: dict[str, Any] = {"plant": device.plant, **dict(device.limits or {})}
    if device.interface:
        overrides["can_interface"] = device.interface
    if device.channel:
        overrides["can_channel"] = device.channel
    if device.node_ids:
        overrides["can_node_ids"] = dict(device.node_ids)
    return settings_with(settings, overrides)


def default_device_spec(settings: Settings) -> dict[str, Any]:
    """What the device ``default`` is made of: the installation's own settings."""
    limits = json.loads(settings.model_dump_json(include=set(LIMIT_KEYS)))
    limits["torque_limit_nm"] = {
        j: float(settings.torque_limit_nm.get(j, DEFAULT_TORQUE_LIMIT_NM)) for j in JOINTS
    }
    spec: dict[str, Any] = {
        "plant": settings.plant,
        "node_ids": dict(settings.can_node_ids),
        "limits": limits,
    }
    if settings.plant != "sim":
        spec["interface"] = settings.can_interface
        spec["channel"] = settings.can_channel
    if settings.server_name:  # one of several servers on one database: it is wired here
        spec["owner_host"] = settings.server_name
    return spec


def ensure_default_device(database: Database, settings: Settings) -> bool:
    """Create the device ``default`` (in the site ``default``, else the first site) from the
    installation's settings if the store has no device yet; whether it did."""
    from sqlalchemy import func, select
    from sqlalchemy.exc import IntegrityError

    from sessions.devices import create_device

    try:
        with database.transaction() as db:
            if db.scalar(select(func.count()).select_from(Device)):
                return False
            sites = list_sites(db)
            site = next((s for s in sites if s.name == DEFAULT_SITE), sites[0] if sites else None)
            if site is None:
                site = Site(name=DEFAULT_SITE)
                db.add(site)
                db.flush()
            create_device(db, DEFAULT_DEVICE, site, **default_device_spec(settings))
    except IntegrityError:  # another server of the database made it at the same moment
        return False
    return True


def device_row(device: Device) -> dict[str, Any]:
    """A device as ``devices list --json`` and ``GET /api/devices`` show it."""
    return {
        "id": device.id,
        "name": device.name,
        "site": device.site.name,
        "plant": device.plant,
        "interface": device.interface,
        "channel": device.channel,
        "node_ids": dict(device.node_ids or {}),
        "limits": dict(device.limits or {}),
        "owner_host": device.owner_host,
    }
