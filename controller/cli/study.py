"""``exotutor study``: the seed's studies re-run in simulation, ours next to the seed's."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Annotated, Any

import typer

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ExotutorError


def _run(study: Callable[..., dict[str, Any]], **kw: Any) -> dict[str, Any]:
    try:
        with ERR_CONSOLE.status("simulating…") as status:
            return study(progress=lambda what: status.update(f"simulating {what}…"), **kw)
    except ExotutorError as err:
        raise fail(err) from None


def seed_table_10(
    steps: Annotated[int, typer.Option(min=10, max=2000, help="Steps per trial.")] = 60,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Seed 002 Table 10: knee MPC vs fixed K = 80 and K = 20, active and passive patient."""
    from controller.sim.studies import markdown_table_10
    from controller.sim.studies import seed_table_10 as study

    out = _run(study, steps=steps, seed=seed)
    if as_json:
        typer.echo(json.dumps(out))
    else:
        typer.echo(markdown_table_10(out))


def seed_5_2(
    steps: Annotated[int, typer.Option(min=10, max=2000, help="Steps per case.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Seed 002 §5.2 (Tables 7-9): per-step optimal stiffness, three joints, three levels."""
    from controller.sim.studies import markdown_5_2
    from controller.sim.studies import seed_5_2 as study

    out = _run(study, steps=steps, seed=seed)
    if as_json:
        typer.echo(json.dumps(out))
    else:
        typer.echo(markdown_5_2(out))


def register(app: typer.Typer) -> None:
    """Add `seed-5-2`, `seed-table-10`."""
    study_app = typer.Typer(no_args_is_help=True, help="Re-run the seed's studies in simulation.")
    app.add_typer(study_app, name="study")
    study_app.command("seed-table-10")(seed_table_10)
    study_app.command("seed-5-2")(seed_5_2)
