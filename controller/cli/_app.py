"""The Typer application of ``exotutor`` and what its commands share (options, errors).

Nothing registers on import: :func:`new_app` makes an empty application and
:func:`controller.cli.register` (then ``backend.cli.build_app``) adds the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def new_app() -> typer.Typer:
    """An ``exotutor`` application without commands."""
    app = typer.Typer(
        add_completion=False,
        no_args_is_help=True,
        help="exotutor: assist-as-needed control of a lower-limb rehabilitation exoskeleton.",
    )
    app.callback()(_root)
    return app


ERR_CONSOLE = Console(stderr=True)
"""Progress bars and errors go to stderr, so ``--json`` output on stdout stays clean."""


def _root() -> None:
    """exotutor: assist-as-needed control of a lower-limb rehabilitation exoskeleton."""


def fail(err: Exception) -> typer.Exit:
    """Print ``err`` for a person and return the exit (status 2) to raise."""
    ERR_CONSOLE.print(f"[bold red]error:[/] {err}", highlight=False)
    return typer.Exit(code=2)


# Arguments several commands share, declared once.
ScenarioArgument = Annotated[
    Path | None, typer.Argument(help="Scenario TOML file; defaults apply without one.")
]
PresetOption = Annotated[
    str | None,
    typer.Option(help="Impairment preset: healthy, mild, moderate, severe, foot-drop."),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
