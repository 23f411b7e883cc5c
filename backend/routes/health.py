"""The server itself: whether it is up (no token needed), and where the 3D leg view is."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response

from backend.deps import AppSettings, CurrentUser, Manager, Scoped, Store
from backend.schemas import ViewerOut
from backend.scope import Scope, session_site
from backend.viewer_proxy import COOKIE, COOKIE_TTL_S, viewer_cookie

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
async def health(manager: Manager, settings: AppSettings, store: Store) -> dict[str, Any]:
    """Whether the server is up (no token needed): plant, this server's name among those
    of its database (``server``), running sessions, e-stop latch
    (``estop_latch_on_disk``: false while the latch in force is not yet on disk, so a restart
    now would not come back so), whether the e-stop listener runs, and whether the store takes
    writes (``store``: available, since, reason, faults; read from memory, never from the store
    itself, so it answers while the store is down)."""
    body: dict[str, Any] = {
        "status": "ok",
        "plant": settings.plant,
        "server": manager.fleet.name,
        "running_sessions": len(manager.running_ids()),
        "estop_latched": manager.estop.latched,
        "estop_latch_on_disk": manager.estop.on_disk,
        "estop_listener": manager.estop.button_socket is not None,
    }
    body["store"] = store.health.status().as_json()
    return body


@router.get("/viewer", response_model=ViewerOut)
def viewer(
    request: Request,
    response: Response,
    principal: CurrentUser,
    scope: Scoped,
    manager: Manager,
    store: Store,
) -> ViewerOut:
    """The 3D leg view for the dashboard's iframe: on this server's origin, behind this
    login (a cookie scoped to ``/viewer`` is set; see :mod:`backend.viewer_proxy`).
    ``session_id`` names the session it shows only to a caller who may see that session."""
    view = getattr(request.app.state, "viewer", None)
    if view is None:
        return ViewerOut(enabled=False)
    response.set_cookie(
        COOKIE,
        viewer_cookie(request.app.state.secret_key, principal),
        max_age=COOKIE_TTL_S,
        path="/viewer",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )
    scheme = "wss" if request.url.scheme == "https" else "ws"
    host = request.headers.get("host", f"{request.url.hostname}:{request.url.port}")
    return ViewerOut(
        enabled=True,
        port=view.port,
        url=f"/viewer/?websocket={scheme}://{host}/viewer/ws&hideViserLogo",
        session_id=_visible_or_none(store, scope, manager.viewed_session()),
    )


def _visible_or_none(store: Store, scope: Scope, session_id: int | None) -> int | None:
    if session_id is None:
        return None
    with store.session() as db:
        site = session_site(db, session_id)
    return session_id if site is not None and scope.sees(site) else None
