"""``exotutor serve``: the server (REST, WebSocket, dashboard, 3D view) under uvicorn."""

from __future__ import annotations

from typing import Annotated

import typer

from controller.cli._app import ERR_CONSOLE, app, fail
from controller.errors import ConfigError


@app.command()
def serve(
    host: Annotated[
        str | None, typer.Option(help="Address to listen on (default EXOTUTOR_HOST or 127.0.0.1).")
    ] = None,
    port: Annotated[
        int | None, typer.Option(help="Port (default EXOTUTOR_PORT or 8000).", min=1, max=65535)
    ] = None,
    log_level: Annotated[str, typer.Option(help="uvicorn log level.")] = "info",
) -> None:
    """Serve the dashboard and the API; settings come from EXOTUTOR_* variables."""
    import uvicorn
    from pydantic import ValidationError

    from backend.app import create_app
    from backend.settings import Settings

    overrides: dict[str, object] = {}
    if host is not None:
        overrides["host"] = host
    if port is not None:
        overrides["port"] = port
    try:
        settings = Settings(**overrides)  # type: ignore[arg-type]
        application = create_app(settings)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        raise fail(ConfigError(f"EXOTUTOR_{field.upper()}: {first['msg']}")) from None
    except ConfigError as err:
        raise fail(err) from None
    ERR_CONSOLE.print(
        f"exotutor on http://{settings.host}:{settings.port}/ (plant {settings.plant}; "
        f"3D view on port {settings.viser_port if settings.viser_enabled else 'off'})",
        highlight=False,
    )
    uvicorn.run(
        application,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        ws="websockets",
        ws_ping_interval=5.0,
        ws_ping_timeout=10.0,
    )
