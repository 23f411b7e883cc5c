"""The installed ``exotutor`` command: the core's commands plus those of sessions and server.

This is the composition root: ``controller`` must not import ``sessions`` or ``backend``, so
the commands that need them are added here, on the same Typer application.
"""

from __future__ import annotations

from backend import commands as _server_commands  # noqa: F401  (registers serve)
from controller.cli import app
from sessions import cli as _sessions_cli  # noqa: F401  (registers report, progress, patients, sessions, db, users)


def main() -> None:
    """Console-script entry point."""
    app(prog_name="exotutor")
