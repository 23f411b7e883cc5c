"""The application factory: settings → store, session manager, 3D view, routes, dashboard.

``create_app(Settings())`` is what ``exotutor serve`` runs under uvicorn. The lifespan opens
the store (migrating it), marks sessions a dead server left running as ``interrupted``,
starts the 3D leg view on its own port, and on shutdown stops every loop (zero torque)
before anything else closes.
"""

from __future__ import annotations

import logging
import sqlite3
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import sqlalchemy.exc
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.trustedhost import TrustedHostMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from backend import viewer_proxy, ws
from backend.accounts import AccountCache, StreamTickets
from backend.audit import ReadLog
from backend.errors import ConflictError
from backend.estop import EStopFirst
from backend.manager import SessionManager
from backend.middleware import BodyLimit, SecurityHeaders
from backend.plans import ForbiddenError
from backend.routes import ROUTERS
from backend.settings import Settings, is_loopback
from backend.throttle import LoginGuard, RateLimitError
from controller.errors import ConfigError, ExotutorError
from sessions.db import open_database
from sessions.errors import (
    ConfirmationError,
    IllegalTransitionError,
    NotFoundError,
    SessionClosedError,
)
from sessions.report_cache import ReportsBusyError
from sessions.store_health import StoreWatch, fault_reason, is_store_fault

LOG = logging.getLogger(__name__)
FRONTEND_DIR = Path(__file__).resolve().parent.parent / "frontend"

STATUS_OF: tuple[tuple[type[Exception], int], ...] = (
    (NotFoundError, 404),
    (ForbiddenError, 403),
    (ConflictError, 409),
    (IllegalTransitionError, 409),
    (SessionClosedError, 409),
    (ConfirmationError, 409),
    (RateLimitError, 429),
    (ReportsBusyError, 429),
    (ConfigError, 422),
    (ExotutorError, 409),
)
"""HTTP status of each domain error (first match): what a client can fix, never a 500."""


def _domain_error(_request: Request, exc: Exception) -> JSONResponse:
    if isinstance(exc, RateLimitError | ReportsBusyError):
        return JSONResponse(
            {"detail": str(exc)},
            status_code=429,
            headers={"Retry-After": str(exc.retry_after_s)},
        )
    for cls, code in STATUS_OF:
        if isinstance(exc, cls):
            return JSONResponse({"detail": str(exc)}, status_code=code)
    return JSONResponse({"detail": str(exc)}, status_code=409)


STORE_FAULTS: tuple[type[Exception], ...] = (
    sqlalchemy.exc.OperationalError,
    sqlalchemy.exc.InterfaceError,
    sqlalchemy.exc.DatabaseError,
    sqlalchemy.exc.TimeoutError,
    sqlite3.Error,
)
"""What the store raises when it cannot be used (see :func:`_store_fault`)."""
STORE_RETRY_AFTER_S = 5


def _store_fault(request: Request, exc: Exception) -> JSONResponse:
    """503 for a store that cannot be used now (locked, disk full or read-only, server down),
    reported to the store's health (the banner, ``GET /api/health``); the server stays up.

    The request's transaction was rolled back: nothing was changed. Anything else raised by
    the database (an integrity error: a bug) stays a 500, logged."""
    if not is_store_fault(exc):
        LOG.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return JSONResponse({"detail": "internal server error"}, status_code=500)
    reason = fault_reason(exc)
    database = getattr(request.app.state, "database", None)
    if database is not None:
        database.health.report_failure(reason)
    LOG.warning("%s %s: the database is unavailable: %s", request.method, request.url.path, reason)
    return JSONResponse(
        {"detail": f"the database is unavailable: {reason}; nothing was changed"},
        status_code=503,
        headers={"Retry-After": str(STORE_RETRY_AFTER_S)},
    )


def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    """422 with, per error, the field's path, the value sent and what is allowed."""
    assert isinstance(exc, RequestValidationError)
    detail = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ())]
        field = ".".join(p for p in loc if p not in ("body", "query", "path")) or ".".join(loc)
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        if "input" in err and not msg.startswith(repr(err["input"])):
            shown = repr(err["input"])
            msg = f"{shown[:60]}: {msg}" if len(shown) <= 60 else msg
        detail.append({"loc": loc, "msg": f"{field} = {msg}", "type": err.get("type")})
    return JSONResponse(jsonable_encoder({"detail": detail}), status_code=422)


def _driver_errors() -> tuple[type[Exception], ...]:
    """PostgreSQL's driver's own errors, where it is installed (raised outside SQLAlchemy)."""
    try:
        import psycopg
    except ImportError:  # pragma: no cover - psycopg is a dependency
        return ()
    return (psycopg.OperationalError, psycopg.InterfaceError)


def _view_source(app: FastAPI) -> Any:
    """What the 3D view shows: the newest running session's latest frame, or nothing."""
    from backend.viewer import snapshot_from_frame

    def source() -> Any:
        manager: SessionManager = app.state.manager
        session_id = manager.viewed_session()
        runtime = manager.runtime(session_id) if session_id is not None else None
        frame = runtime.latest_frame() if runtime is not None else None
        if runtime is None or frame is None:
            return None
        exo = runtime.setup.exoskeleton
        return snapshot_from_frame(
            frame,
            runtime.setup.gait,
            tuple(bool(a) for a in exo.active_mask),
            runtime.setup.torque_limit_nm,
            runtime.status().safety_state,
        )

    return source


def _start_viewer(app: FastAPI, settings: Settings) -> tuple[Any, Any] | None:
    if not settings.viser_enabled:
        return None
    from backend.viewer import LegViewer, ViewerFeed
    from controller.model.anthropometry import Subject, human_segments

    lengths = human_segments(Subject()).length_m
    viewer = LegViewer(
        tuple(float(x) for x in lengths), host=settings.viser_host, port=settings.viser_port
    )
    feed = ViewerFeed(viewer, _view_source(app), settings.viewer_rate_hz).start()
    LOG.info("3D leg view on http://%s:%d/", settings.viser_host, viewer.port)
    return viewer, feed


GIL_SWITCH_INTERVAL_S = 0.001
"""How long a thread of the server may hold the GIL while another waits for it (Python's
default: 5 ms). The event loop (the e-stop's reply, the sockets) wakes dozens of times per
request; behind a busy pump or recorder thread each wake-up waited up to 5 ms."""


def _start_estop_listener(manager: SessionManager, settings: Settings, secret_key: str) -> None:
    """The e-stop listener process owns the words, one real-time priority above the loops,
    its button socket in the data directory (:mod:`backend.estop_listener`) and its HTTP door
    on the server's host (:mod:`backend.estop_http`)."""
    from backend.estop_listener import DoorSettings
    from backend.security import ALGORITHM
    from sessions.db import data_dir

    directory = Path(settings.data_dir) if settings.data_dir else data_dir()
    priority = settings.loop_realtime_priority
    door = None
    if settings.estop_door:
        door = DoorSettings(
            settings.host,
            settings.estop_port,
            secret_key,
            ALGORITHM,
            settings.tls_cert,
            settings.tls_key,
        )
    manager.estop.start_listener(directory, min(99, priority + 1) if priority else 0, door)


def trusted_hosts(settings: Settings) -> list[str]:
    """Host names the server answers to (a guard against DNS rebinding and forged links):
    the loopback names (the machine itself: a healthcheck), ``host``, and the names given,
    which off loopback must be (:meth:`Settings.check_deployable`); never ``*`` by default."""
    names = {"127.0.0.1", "localhost", "::1", "[::1]", *settings.host_names()}
    if is_loopback(settings.host):
        names.add(settings.host)
    return sorted(names)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The exotutor server (REST, WebSocket, dashboard) configured by ``settings``.

    Raises:
        ConfigError: settings that are unsafe to serve (see :meth:`Settings.check_deployable`).
    """
    settings = settings if settings is not None else Settings()
    secret_key = settings.signing_key()  # refuses a CAN plant without an explicit key

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        database = open_database(settings.database_url, spool_dir=settings.spool_dir())
        app.state.database = database
        app.state.accounts = AccountCache(database)
        app.state.manager = SessionManager(settings, database, secret_key=secret_key).open()
        app.state.read_log = ReadLog(app.state.manager.audit)
        store_watch = StoreWatch(database.probe, database.health).start()
        _start_estop_listener(app.state.manager, settings, secret_key)
        if settings.warm_up_at_start and not settings.standby_loop:
            from controller.runtime.loop_process import warm_up_in_background

            warm_up_in_background()
        view = _start_viewer(app, settings)
        app.state.viewer = view[0] if view else None
        try:
            yield
        finally:
            app.state.manager.close()
            store_watch.close()
            app.state.accounts.close()
            from backend.estimates import shutdown_estimators
            from backend.jobs import JOBS
            from sessions.report_cache import shutdown_workers

            shutdown_workers()
            shutdown_estimators()
            JOBS.close()
            if view is not None:
                view[1].stop()
                view[0].close()
            database.close()

    app = FastAPI(
        title="exotutor",
        version="0.1.0",
        description="Assist-as-needed lower-limb exoskeleton: sessions, live control, telemetry.",
        lifespan=lifespan,
        # /docs is frontend/docs/ (Swagger UI vendored, started by an external script): it
        # works offline and under the no-inline-script policy, where FastAPI's page does not
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.secret_key = secret_key
    app.state.tickets = StreamTickets()
    app.state.login_guard = LoginGuard()
    for cls, _code in STATUS_OF:
        app.add_exception_handler(cls, _domain_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    for cls in (*STORE_FAULTS, *_driver_errors()):
        app.add_exception_handler(cls, _store_fault)

    def door_port() -> int | None:
        manager = getattr(app.state, "manager", None)
        return manager.estop.direct_port if manager is not None else None

    app.add_middleware(SecurityHeaders, frame_src="http: https:", hsts=True, door_port=door_port)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=trusted_hosts(settings))
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)  # outermost: first
    if settings.allowed_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.allowed_origins,
            allow_methods=["*"],
            allow_headers=["Authorization", "Content-Type"],
        )
    app.add_middleware(EStopFirst)  # outermost of ours: a press is sent before anything else
    for router in ROUTERS:
        app.include_router(router)
    app.include_router(ws.router)
    app.include_router(viewer_proxy.router)
    if FRONTEND_DIR.is_dir():
        app.mount("/", StaticFiles(directory=FRONTEND_DIR, html=True), name="dashboard")
    return app
