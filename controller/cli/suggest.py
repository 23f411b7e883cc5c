"""``exotutor suggest``: suggested assistance settings from a short assessment walk."""

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from controller.cli._app import ERR_CONSOLE, JsonOption, PresetOption, ScenarioArgument, fail
from controller.errors import ExotutorError


def suggest(
    scenario: ScenarioArgument = None,
    preset: PresetOption = None,
    seed: Annotated[int | None, typer.Option(help="Seed of every random draw.")] = None,
    steps: Annotated[int, typer.Option(min=2, max=200, help="Steps of the assessment walk.")] = 8,
    as_json: JsonOption = False,
) -> None:
    """Walk a few steps at low assistance, estimate the patient's impedance per joint and
    sub-phase (augmented estimator), and suggest each actuated joint's stiffness and damping
    by the per-step optimum (seed 002 §4.3)."""
    from controller.control.suggest import suggest_from_estimates
    from controller.sim.assessment import assess
    from controller.sim.scenario import load_scenario

    overrides: dict[str, object] = {}
    if preset is not None:
        overrides["preset"] = preset
    if seed is not None:
        overrides["seed"] = seed
    try:
        sc = load_scenario(scenario, overrides)
        with ERR_CONSOLE.status("assessment walk…"):
            k, b, used = assess(sc.setup, steps)
        found = suggest_from_estimates(sc.setup, k, b, used)
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(found.as_dict(), indent=2))
        return
    table = Table(title=f"suggested settings ({used} steps assessed, preset {sc.preset})")
    for col in ("joint", "K (N·m/rad)", "B (N·m·s/rad)", "why"):
        table.add_column(col)
    for joint, s in found.joints.items():
        table.add_row(
            joint, f"{s.stiffness_nm_per_rad:.1f}", f"{s.damping_nms_per_rad:.2f}", s.reason
        )
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add `suggest`."""
    app.command()(suggest)
