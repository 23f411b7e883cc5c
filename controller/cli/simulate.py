"""``exotutor simulate``: one simulated walking session."""

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, JsonOption, PresetOption, ScenarioArgument, fail
from controller.errors import ExotutorError

if TYPE_CHECKING:
    from controller.sim.simulator import Simulator
    from controller.system.result import SimulationResult


def _overrides(**flags: Any) -> dict[str, Any]:
    """Flags given on the command line, as a nested scenario dict."""
    out: dict[str, Any] = {}
    paths = {
        "preset": ("preset",),
        "exoskeleton": ("exoskeleton", "configuration"),
        "actuator": ("exoskeleton", "actuator"),
        "controller": ("controller", "kind"),
        "stiffness": ("controller", "stiffness_nm_per_rad"),
        "damping": ("controller", "damping_nms_per_rad"),
        "alpha": ("controller", "alpha"),
        "beta": ("controller", "beta"),
        "stiffness_max": ("controller", "stiffness_max_nm_per_rad"),
        "participation": ("patient", "participation"),
        "speed": ("gait", "speed_kmh"),
        "steps": ("steps",),
        "seed": ("seed",),
    }
    for name, value in flags.items():
        if value is None:
            continue
        *parents, leaf = paths[name]
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def simulate(
    scenario: ScenarioArgument = None,
    preset: PresetOption = None,
    exoskeleton: Annotated[
        str | None,
        typer.Option(help="Configuration: hip, hip-knee, knee-ankle, ankle, knee (default), full."),
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(help="Controller kind: transparent, fixed, optimal, mpc, oscillator."),
    ] = None,
    stiffness: Annotated[
        float | None,
        typer.Option(help="Robot stiffness K_r, N m/rad (fixed; initial for optimal, mpc)."),
    ] = None,
    damping: Annotated[
        float | None, typer.Option(help="Robot damping B_r, N m s/rad (fixed, optimal, mpc).")
    ] = None,
    alpha: Annotated[
        float | None, typer.Option(help="Weight of squared tracking error, 1/rad^2 (optimal, mpc).")
    ] = None,
    beta: Annotated[
        float | None, typer.Option(help="Weight of squared robot torque, 1/(N m)^2 (optimal, mpc).")
    ] = None,
    stiffness_max: Annotated[
        float | None, typer.Option(help="Upper bound K_max of the robot stiffness, N m/rad.")
    ] = None,
    participation: Annotated[str | None, typer.Option(help="Patient: active or passive.")] = None,
    speed: Annotated[float | None, typer.Option(help="Walking speed, km/h.")] = None,
    actuator: Annotated[str | None, typer.Option(help="Torque source: ideal or rsea.")] = None,
    steps: Annotated[int | None, typer.Option(help="Number of steps (swing phases).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of every random draw.")] = None,
    plant: Annotated[
        str,
        typer.Option(
            help="sim (the simulator) or can-emulator (the CAN path to an emulated drive)."
        ),
    ] = "sim",
    as_json: JsonOption = False,
    out: Annotated[
        Path | None, typer.Option(help="Write the full time series to FILE (.npz or .csv).")
    ] = None,
) -> None:
    """Simulate a walking session: a patient preset against one controller."""
    from controller.sim.export import write_time_series
    from controller.sim.scenario import load_scenario
    from controller.sim.simulator import Simulator
    from controller.sim.summary import summarize

    try:
        sc = load_scenario(
            scenario,
            _overrides(
                preset=preset,
                exoskeleton=exoskeleton,
                actuator=actuator,
                controller=controller,
                stiffness=stiffness,
                damping=damping,
                alpha=alpha,
                beta=beta,
                stiffness_max=stiffness_max,
                participation=participation,
                speed=speed,
                steps=steps,
                seed=seed,
            ),
        )
        if out is not None and out.suffix.lower() not in (".npz", ".csv"):
            raise ExotutorError(f"--out {out}: the file must end in .npz or .csv")
        if plant == "sim":
            result = run_with_progress(Simulator(sc.setup, sc.make_controller()), sc.steps)
        else:
            from controller.cli.hardware import simulate_on_plant

            result = simulate_on_plant(plant, sc.setup, sc.make_controller(), sc.steps)
        if out is not None:
            write_time_series(result, out)
    except ExotutorError as err:
        raise fail(err) from None
    summary = summarize(result, sc.preset)
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        _print_summary(summary, out)


def run_with_progress(sim: "Simulator", steps: int) -> "SimulationResult":
    """Run ``sim``, with a progress bar on stderr when it is a terminal."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    if not ERR_CONSOLE.is_terminal:
        return sim.run(steps)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeRemainingColumn(),
        console=ERR_CONSOLE,
        transient=True,
    ) as progress:
        task = progress.add_task("simulate", total=steps)
        return sim.run(steps, lambda done, _total: progress.update(task, completed=done))


def _print_summary(summary: dict[str, Any], out: Path | None) -> None:
    from rich.table import Table

    console = Console()
    exo = summary["exoskeleton"]
    console.print(
        f"[bold]{summary['controller']}[/] controller, preset [bold]{summary['preset']}[/] "
        f"({summary['participation']}), exoskeleton {exo['configuration'] or exo['modes']}, "
        f"{summary['speed_kmh']} km/h, {summary['steps']} steps",
        highlight=False,
    )
    table = Table(title=f"last {summary['metrics_last_steps']} steps (seed 002 eqs. 5.1-5.3)")
    for col in ("joint", "mode", "E_RMS (deg)", "tau_user RMS (N m)", "tau_robot RMS (N m)"):
        table.add_column(col, justify="right")
    for joint, m in summary["per_joint"].items():
        table.add_row(
            joint,
            exo["modes"][joint],
            f"{m['e_rms_deg']:.3f}",
            f"{m['tau_user_rms_nm']:.3f}",
            f"{m['tau_robot_rms_nm']:.3f}",
        )
    m = summary["metrics"]
    table.add_row(
        "[bold]actuated mean",
        "",
        f"[bold]{m['e_rms_deg']:.3f}",
        f"[bold]{m['tau_user_rms_nm']:.3f}",
        f"[bold]{m['tau_robot_rms_nm']:.3f}",
    )
    console.print(table)
    factor = summary["simulated_time_s"] / max(summary["wall_time_s"], 1e-9)
    console.print(
        f"{summary['simulated_time_s']:.1f} s simulated (the swing phases of "
        f"{summary['walking_time_s']:.1f} s of walking) in "
        f"{summary['wall_time_s']:.2f} s ({factor:.0f}x real time)",
        highlight=False,
    )
    if out is not None:
        console.print(f"time series written to {out}", highlight=False)


def register(app: typer.Typer) -> None:
    """Add `simulate`."""
    app.command()(simulate)
