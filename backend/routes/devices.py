"""Devices: a site's exoskeletons (``GET /api/devices``, scoped to the caller's sites as
patients are), each one's health, and each one's own e-stop.

``POST /api/devices/{id}/estop`` sets only the word of the device's live session, through
the e-stop listener as the global press does (:meth:`backend.estop.EStopService.
press_sessions`); it does not latch the global e-stop, so other devices run on. The global
``POST /api/estop`` still stops every device.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request

from backend.deps import Manager, ReadDB, Scoped, SignedUser, Therapist, VisibleDevice
from backend.devices import device_row
from backend.estop_forward import FORWARDED_HEADER, forward, not_reached
from backend.fleet import Peer
from backend.schemas import DeviceHealthOut, DeviceOut, EStopOut
from sessions.devices import list_devices, live_session_on
from sessions.models import Device

router = APIRouter(prefix="/api", tags=["devices"])


def _device_name(
    device_id: VisibleDevice, db: ReadDB, manager: Manager
) -> tuple[int, str, Peer | None]:
    device = db.get(Device, device_id)
    assert device is not None  # VisibleDevice checked it
    return device.id, device.name, manager.fleet.owner(device.owner_host)


DeviceName = Annotated[tuple[int, str, Peer | None], Depends(_device_name)]
"""The id and name of the device in the path and the other server it is wired to, if any
(read in the thread pool, never on the event loop)."""


@router.get("/devices", response_model=list[DeviceOut])
def get_devices(_: Therapist, scope: Scoped, db: ReadDB, manager: Manager) -> list[DeviceOut]:
    """The devices of the caller's sites (every one for the global admin), each with its live
    session (a device another server of the database runs: as that server stored it)."""
    sites = None if scope.sites is None else sorted(scope.sites)
    out = []
    for d in list_devices(db, sites):
        session = manager.admission.holder(d.name)
        if session is None and manager.fleet.owner(d.owner_host) is not None:
            session = live_session_on(db, d.id)
        out.append(DeviceOut(**device_row(d), session=session))
    return out


@router.get("/devices/{device_id}/health", response_model=DeviceHealthOut)
def device_health(
    device_id: VisibleDevice, _: Therapist, db: ReadDB, manager: Manager
) -> DeviceHealthOut:
    """Whether the device is fit to run: its live session's loop state, safety state and the
    stop that holds it (the last fault); a simulated device is ok unless its session is
    stopped."""
    device = db.get(Device, device_id)
    assert device is not None  # VisibleDevice checked it
    session = manager.admission.holder(device.name)
    live = manager.live(session) if session is not None else None
    owner = manager.fleet.owner(device.owner_host)
    if live is None and owner is not None:
        return DeviceHealthOut(
            device=device.name,
            plant=device.plant,
            ok=True,
            message=f"wired to server {owner.described()}: its health is known there",
        )
    if live is None:
        return DeviceHealthOut(
            device=device.name,
            plant=device.plant,
            ok=True,
            message="idle: no session runs on it"
            + ("" if device.plant == "sim" else " (exotutor devices check NAME tests its drives)"),
        )
    stopped = live.safety_state in ("stopped", "estop")
    assert session is not None  # live is None without one
    runtime = manager.runtime(session)
    plant = runtime.plant_health() if runtime is not None else None
    return DeviceHealthOut(
        device=device.name,
        plant=device.plant,
        ok=not stopped,
        session=session,
        run_state=live.run_state,
        safety_state=live.safety_state,
        drive_state=plant.drive_state if plant is not None else None,
        heartbeat_age_ms=None
        if plant is None or plant.heartbeat_age_ms is None
        else round(plant.heartbeat_age_ms, 1),
        bus_load_pct=None
        if plant is None or plant.bus_load_pct is None
        else round(plant.bus_load_pct, 2),
        last_fault=live.stop,
        message=(live.stop or {}).get("message", "stopped")
        if stopped
        else f"session {session} is {live.run_state}",
    )


@router.post("/devices/{device_id}/estop", response_model=EStopOut)
async def device_estop(
    device: DeviceName, principal: SignedUser, manager: Manager, request: Request
) -> EStopOut:
    """Zero torque on this device's live session (every one, on a shared simulator) from its
    next tick, every other device running on; it holds until ``POST /api/estop/reset`` and
    the session's Resume. One audit row.

    A device wired to another server of the database: what runs of it here stops first (as
    a rule nothing), then the press is sent on to that server (``servers``, ``not_reached``)."""
    device_id, name, owner = device
    ids = manager.admission.sessions_on(name)
    origin = request.headers.get(FORWARDED_HEADER)
    pressed = await manager.estop.press_sessions(principal, ids, f"device {name}", origin)
    servers = {}
    if owner is not None and origin is None:
        path = f"/api/devices/{device_id}/estop"
        key = str(request.app.state.secret_key)
        servers = await forward(manager.fleet, [owner], path, key, principal)
    return EStopOut(
        servers=servers,
        not_reached=not_reached(servers),
        latched=pressed.latch.latched,
        sessions=pressed.sessions,
        ticks=pressed.ticks,
        by=principal.username,
        acknowledged=pressed.acknowledged,
        received_ns=pressed.received_ns,
        set_ns=pressed.set_ns,
        via=pressed.via,
        generations=pressed.generations,
    )
