"""Every command's ``--help`` says what the command is and takes (content, not timing: the
timing is ``exotutor bench help``); what keeps it fast is checked here too."""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import typer
from typer.core import TyperArgument, TyperOption
from typer.main import get_command
from typer.testing import CliRunner

from backend.cli import build_app
from controller.bench.help import command_paths

APP = build_app()
ROOT = get_command(APP)
PATHS = command_paths(ROOT)


def _command(path: list[str]) -> Any:
    command = ROOT
    for name in path:
        command = command.commands[name]
    return command


def _flat(text: str) -> str:
    """The help without its box drawing and line wrapping: words separated by one space."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


def _help(path: list[str]) -> str:
    # Wide enough that no help text is wrapped in the middle of a word.
    result = CliRunner().invoke(
        APP, [*path, "--help"], env={"COLUMNS": "400"}, prog_name="exotutor"
    )
    assert result.exit_code == 0, (path, result.output)
    return result.output


def _texts(command: Any) -> Iterator[str]:
    """What the help of ``command`` must show: its flags, the help of each parameter and of each
    subcommand, its own first paragraph."""
    if command.help:
        yield inspect.cleandoc(command.help).split("\n\n")[0]
    for param in command.params:
        if isinstance(param, TyperOption) and not param.hidden:
            yield param.opts[0]
            if param.help:
                yield param.help
        elif isinstance(param, TyperArgument) and param.help:
            yield param.help
    for name, sub in getattr(command, "commands", {}).items():
        if not sub.hidden:
            yield name
            if sub.short_help or sub.help:
                yield (sub.short_help or inspect.cleandoc(sub.help)).split("\n")[0]


def test_the_walk_reaches_every_group_and_command() -> None:
    names = {" ".join(p) for p in PATHS}
    # one command from each part of the tree: the core, its groups, the store, the server
    assert {"", "simulate", "bench loop", "bench help", "study run", "users add", "serve"} <= names
    assert len(PATHS) > 30


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(["exotutor", *p]))
def test_help_shows_the_command_its_parameters_and_subcommands(path: list[str]) -> None:
    shown = _flat(_help(path))
    assert shown.startswith(_flat(f"Usage: {' '.join(['exotutor', *path])} "))
    missing = [t for t in _texts(_command(path)) if _flat(t) not in shown]
    assert not missing, f"exotutor {' '.join(path)} --help does not show {missing}"


def _callbacks(app: typer.Typer) -> Iterator[Callable[..., Any]]:
    for info in app.registered_commands:
        if info.callback:
            yield info.callback
    for group in app.registered_groups:
        if group.typer_instance:
            yield from _callbacks(group.typer_instance)


def test_commands_have_no_string_annotations() -> None:
    # Typer evaluates a string annotation (``from __future__ import annotations``) twice per
    # parameter on every start, compiling it each time: about a third of a --help's time
    # before the core's command modules dropped the future import.
    strings = [
        f"{func.__module__}.{func.__name__}"
        for func in _callbacks(APP)
        if func.__module__.startswith(("controller.", "sessions.", "backend."))
        and any(isinstance(a, str) for a in func.__annotations__.values())
    ]
    assert not strings, strings
