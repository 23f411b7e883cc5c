"""The installed ``exotutor`` command (``[project.scripts]`` points here): the composition root.

``controller`` must not import ``sessions`` or ``backend``, so the whole command line is put
together here: the core's commands, then the session store's, then the server's. Each group
imports its heavy modules inside its commands, so ``exotutor --help`` imports no numerical
kernel, web framework or database driver.
"""

from __future__ import annotations

import typer

import controller.cli
from backend import commands as server_commands
from controller.cli._app import new_app
from sessions import cli as sessions_commands
from sessions import course_cli


def build_app() -> typer.Typer:
    """Every ``exotutor`` command on one application."""
    app = new_app()
    controller.cli.register(app)
    sessions_commands.register(app)
    course_cli.register(app)
    server_commands.register(app)
    return app


def main() -> None:
    """Console-script entry point."""
    build_app()(prog_name="exotutor")
