"""``exotutor course simulate``: a course of therapy through the loop and a temporary store
(:mod:`sessions.course`), one progress line per session on stderr."""

import json
import tomllib
from pathlib import Path
from typing import Annotated, Any

import typer

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ConfigError, ExotutorError


def course_simulate(
    scenario: Annotated[
        Path | None, typer.Argument(help="Scenario TOML file; defaults without one.")
    ] = None,
    preset: Annotated[
        str, typer.Option(help="The patient's impairment at the first session.")
    ] = "moderate",
    sessions: Annotated[int, typer.Option(help="Number of sessions.", min=1, max=100)] = 10,
    recovery: Annotated[
        float,
        typer.Option(
            help="Fraction of the gap to the healthy stiffness the patient closes per session "
            "(> 0 recovers, < 0 regresses, -1 < R < 1)."
        ),
    ] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of the first session (session n: seed + n).")] = 1,
    steps: Annotated[
        int | None, typer.Option(help="Steps per session (default the scenario's).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Simulate a course of sessions, each planned from the ones before (docs/plan.md)."""
    from sessions.course import simulate_course

    raw: dict[str, Any] = {}
    if scenario is not None:
        try:
            raw = tomllib.loads(scenario.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise fail(ConfigError(f"scenario file {scenario}: {err}")) from None

    def line(n: int, total: int, entry: dict[str, Any]) -> None:
        s, o = entry["settings"], entry["outcomes"]
        k_hat = [
            round(k, 1) if k is not None else None
            for k in entry["estimates"]["patient_stiffness_nm_per_rad"]
        ]
        ERR_CONSOLE.print(
            f"session {n}/{total}: {s['controller']} beta {s.get('beta')} ceiling "
            f"{s.get('stiffness_max_nm_per_rad')} speed {s['speed_kmh']} km/h | patient K {k_hat} | "
            f"robot K {o['robot_stiffness_nm_per_rad']:.1f} N·m/rad, E_RMS {o['e_rms_deg']:.2f}°",
            highlight=False,
            soft_wrap=True,
        )

    try:
        out = simulate_course(
            raw,
            preset=preset,
            sessions=sessions,
            recovery=recovery,
            seed=seed,
            steps=steps,
            progress=line,
        )
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return
    change = out["robot_stiffness_change"]
    typer.echo(
        f"{sessions} sessions, recovery {recovery:g}: mean robot knee stiffness "
        f"{'n/a' if change is None else f'{100 * change:+.0f} %'} from the first session to the last"
    )


def register(app: typer.Typer) -> None:
    """Add the ``course`` group."""
    course_app = typer.Typer(no_args_is_help=True, help="A course of therapy, simulated.")
    app.add_typer(course_app, name="course")
    course_app.command("simulate")(course_simulate)
