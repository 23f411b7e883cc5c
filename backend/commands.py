"""``exotutor serve``: the server (REST, WebSocket, dashboard, 3D view) under uvicorn;
``exotutor doctor``: what is wrong with an installation (:mod:`backend.doctor`)."""

from pathlib import Path
from typing import Annotated

import typer

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ConfigError


def serve(
    host: Annotated[
        str | None, typer.Option(help="Address to listen on (default EXOTUTOR_HOST or 127.0.0.1).")
    ] = None,
    port: Annotated[
        int | None, typer.Option(help="Port (default EXOTUTOR_PORT or 8000).", min=1, max=65535)
    ] = None,
    log_level: Annotated[str, typer.Option(help="uvicorn log level.")] = "info",
    demo: Annotated[
        bool,
        typer.Option(
            help="Development on loopback only: if nobody can log in yet, add the users "
            "therapist, researcher and admin with the password 'exotutor-demo'."
        ),
    ] = False,
    tls_cert: Annotated[
        Path | None,
        typer.Option(help="TLS certificate, PEM with its chain (default EXOTUTOR_TLS_CERT)."),
    ] = None,
    tls_key: Annotated[
        Path | None,
        typer.Option(help="The certificate's private key, PEM (default EXOTUTOR_TLS_KEY)."),
    ] = None,
    behind_proxy: Annotated[
        str | None,
        typer.Option(
            metavar="ADDR",
            help="The address of the reverse proxy that terminates TLS (default "
            "EXOTUTOR_BEHIND_PROXY); only its forwarded headers are believed.",
        ),
    ] = None,
) -> None:
    """Serve the dashboard and the API; settings come from EXOTUTOR_* variables.

    Off loopback it refuses to start without TLS (its own or a proxy's), trusted host
    names and an explicit signing key (docs/server.md, "On a hospital network")."""
    import uvicorn
    from pydantic import ValidationError

    from backend.app import create_app
    from backend.settings import Settings

    overrides: dict[str, object] = {}
    if host is not None:
        overrides["host"] = host
    if port is not None:
        overrides["port"] = port
    for name, value in (
        ("tls_cert", tls_cert),
        ("tls_key", tls_key),
        ("behind_proxy", behind_proxy),
    ):
        if value is not None:
            overrides[name] = value
    try:
        settings = Settings(**overrides)  # type: ignore[arg-type]
        application = create_app(settings)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        msg = str(first["msg"]).removeprefix("Value error, ")
        raise fail(ConfigError(f"EXOTUTOR_{field.upper()} = {msg}")) from None
    except ConfigError as err:
        raise fail(err) from None
    if demo:
        try:
            _add_demo_users(settings)
        except ConfigError as err:
            raise fail(err) from None
    scheme = "https" if settings.tls_cert is not None else "http"
    ERR_CONSOLE.print(
        f"exotutor on {scheme}://{settings.host}:{settings.port}/ (plant {settings.plant}; "
        f"3D view on port {settings.viser_port if settings.viser_enabled else 'off'})",
        highlight=False,
    )
    from backend.estop_parse import estop_first_protocol
    from backend.logs import log_config

    protocol = estop_first_protocol(application.state) if settings.estop_at_parse else None

    uvicorn.run(
        application,
        log_config=log_config(),
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        http=protocol or "auto",
        ws="websockets-sansio",  # sends wait while the socket is paused (backpressure)
        ws_ping_interval=5.0,
        ws_ping_timeout=10.0,
        ssl_certfile=str(settings.tls_cert) if settings.tls_cert is not None else None,
        ssl_keyfile=str(settings.tls_key) if settings.tls_key is not None else None,
        # forwarded headers only from the named proxy; without one, nobody's (a local
        # client must not pick the address its logins are throttled by)
        proxy_headers=settings.behind_proxy is not None,
        forwarded_allow_ips=settings.behind_proxy or "",
    )


DEMO_PASSWORD = "exotutor-demo"


def _add_demo_users(settings: object) -> None:
    """One user per role on an empty store (development on loopback only).

    Raises:
        ConfigError: outside development mode or on a non-loopback host.
    """
    from sqlalchemy import func, select

    from backend.settings import Settings, is_loopback
    from sessions.db import open_database
    from sessions.models import User
    from sessions.repository import create_user

    assert isinstance(settings, Settings)
    if settings.mode != "development" or not is_loopback(settings.host):
        raise ConfigError("--demo: only in development mode on a loopback host")
    database = open_database(settings.database_url)
    try:
        with database.transaction() as db:
            if db.scalar(select(func.count()).select_from(User)):
                return
            for role in ("therapist", "researcher", "admin"):
                create_user(db, role, role, DEMO_PASSWORD)
    finally:
        database.close()
    ERR_CONSOLE.print(
        f"demo users therapist, researcher, admin added (password {DEMO_PASSWORD!r})",
        highlight=False,
    )


def doctor(
    json_out: Annotated[bool, typer.Option("--json", help="One JSON object per check.")] = False,
) -> None:
    """Check this installation (the EXOTUTOR_* settings of the server that would start here)
    and say what is wrong: one line per check, OK, WARN or FAIL, and what to do.
    Exits 1 if any check fails."""
    from backend.doctor import main

    raise typer.Exit(main(json_out))


def register(app: typer.Typer) -> None:
    """Add `serve`, `doctor` and `devices` (called by the composition root, never on import)."""
    from backend import devices_cli

    app.command()(serve)
    app.command()(doctor)
    devices_cli.register(app)
