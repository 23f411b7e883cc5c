"""The Typer application of ``exotutor`` and what its commands share (options, errors).

Nothing registers on import: :func:`new_app` makes an empty application and
:func:`controller.cli.register` (then ``backend.cli.build_app``) adds the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from typer.core import TyperGroup


class _HelpFlagAsIs:
    """The help flag's value as the parser gave it: ``None`` (not given) or ``True``."""

    def coerce(self, value: Any, param: Any, ctx: Any) -> Any:
        return value


class RootGroup(TyperGroup):
    """The ``exotutor`` group: Typer's, minus a Pydantic import on every subcommand's help.

    Typer (0.29) converts each group's ``--help`` flag through a Pydantic ``TypeAdapter``
    even when the flag is absent, so ``exotutor bench loop --help`` imported Pydantic (about
    a quarter of a second) for the two parent groups' flags. The flag needs no conversion:
    before parsing, every group's help option gets a pass-through in place of the adapter.
    A Typer without that attribute is left alone (correct, only slower).
    """

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:  # Typer's own Context
        _skip_help_flag_coercion(self, ctx)
        return super().parse_args(ctx, args)


def _skip_help_flag_coercion(group: Any, ctx: Any) -> None:
    """Give ``group``'s and its subgroups' help options the pass-through (see RootGroup)."""
    if "help_option_names" in (group.context_settings or {}):
        return  # its own help names: its option is made with its own context, later
    option = group.get_help_option(ctx)
    if option is not None and getattr(option, "_runtime_param", False) is None:
        option._runtime_param = _HelpFlagAsIs()
    for sub in getattr(group, "commands", {}).values():
        if hasattr(sub, "commands"):
            _skip_help_flag_coercion(sub, ctx)


def new_app() -> typer.Typer:
    """An ``exotutor`` application without commands."""
    app = typer.Typer(
        cls=RootGroup,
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
