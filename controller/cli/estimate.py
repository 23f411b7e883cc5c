"""``exotutor estimate``: simulate a session and estimate the patient from its measured signals."""

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, JsonOption, PresetOption, ScenarioArgument, fail
from controller.errors import ConfigError, ExotutorError
from controller.estimation.registry import DEFAULT_ESTIMATOR

if TYPE_CHECKING:
    from controller.estimation.impedance_ls import ImpedanceEstimate
    from controller.sim.simulator import Simulator
    from controller.system.result import SimulationResult

PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def estimate(
    scenario: ScenarioArgument = None,
    preset: PresetOption = None,
    estimator: Annotated[
        str, typer.Option(help="Patient-torque estimator: observer, kalman, augmented.")
    ] = DEFAULT_ESTIMATOR,
    as_json: JsonOption = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Plot true and estimated patient torque to FILE (.png, .svg, .pdf)."),
    ] = None,
) -> None:
    """Estimate the patient's torque, stiffness and damping (seed 002 §4.1-4.2) and compare
    them with what the simulator drew."""
    from controller.estimation.registry import ESTIMATORS
    from controller.sim.evaluation import estimation_report
    from controller.sim.scenario import load_scenario
    from controller.sim.simulator import Simulator

    try:
        if estimator not in ESTIMATORS:
            raise ConfigError(
                f"--estimator {estimator!r}: allowed values are {', '.join(ESTIMATORS)}"
            )
        if plot is not None and plot.suffix.lower() not in PLOT_SUFFIXES:
            raise ConfigError(f"--plot {plot}: the file must end in {', '.join(PLOT_SUFFIXES)}")
        sc = load_scenario(scenario, {"preset": preset} if preset is not None else {})
        result, found = _run(Simulator(sc.setup, sc.make_controller()), sc.steps, estimator)
    except ExotutorError as err:
        raise fail(err) from None
    report = estimation_report(result, found)
    if plot is not None:
        _plot(result, found, plot)
    if as_json:
        typer.echo(json.dumps(report, indent=2))
    else:
        _print(report, sc.steps, plot)


def _run(
    sim: "Simulator", steps: int, estimator: str
) -> "tuple[SimulationResult, ImpedanceEstimate]":
    """Simulate, then estimate, with one progress bar each on a terminal (stderr)."""
    from rich.progress import BarColumn, Progress, TextColumn

    from controller.estimation.impedance_ls import estimate_impedance

    if not ERR_CONSOLE.is_terminal:
        result = sim.run(steps)
        return result, estimate_impedance(result, estimator)
    with Progress(
        TextColumn("{task.description:<11}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        console=ERR_CONSOLE,
        transient=True,
    ) as progress:
        run = progress.add_task("simulating", total=steps)
        result = sim.run(steps, lambda done, _total: progress.update(run, completed=done))
        fit = progress.add_task("estimating", total=steps)
        found = estimate_impedance(
            result, estimator, progress=lambda done, _total: progress.update(fit, completed=done)
        )
    return result, found


def _error_pct(estimated: float | None, true: float) -> str:
    if estimated is None:
        return "-"
    if true == 0.0:
        return f"{estimated - true:+.3f} abs"
    return f"{100.0 * (estimated / true - 1.0):+.1f} %"


def _print(report: dict[str, Any], steps: int, plot: Path | None) -> None:
    from rich.table import Table

    console = Console()
    table = Table(
        title=f"patient estimation, {report['estimator']} estimator, mean of {steps} steps"
    )
    for col in ("joint", "sub-phase", "K true", "K est.", "K error", "B true", "B est.", "B error"):
        table.add_column(col, justify="right")
    for joint, phases in report["joints"].items():
        for name, p in phases.items():
            k_est, b_est = p["stiffness_est"], p["damping_est"]
            table.add_row(
                joint,
                name[-1],
                f"{p['stiffness_true']:.2f}",
                "-" if k_est is None else f"{k_est:.2f}",
                _error_pct(k_est, p["stiffness_true"]),
                f"{p['damping_true']:.3f}",
                "-" if b_est is None else f"{b_est:.3f}",
                _error_pct(b_est, p["damping_true"]),
            )
    console.print(table)
    console.print(
        "K in N m/rad, B in N m s/rad; true values are the means of the simulator's draws."
    )
    rms = ", ".join(f"{j} {v:.3f}" for j, v in report["torque_rms_error_nm"].items())
    console.print(f"patient torque RMS error (N m): {rms}", highlight=False)
    if plot is not None:
        console.print(f"plot written to {plot}", highlight=False)


def _plot(result: "SimulationResult", found: "ImpedanceEstimate", path: Path) -> None:
    """True and estimated patient torque over the last step, one panel per present joint."""
    import numpy as np
    from matplotlib.figure import Figure  # Agg canvas: no display needed

    from controller.model.conventions import JOINTS

    joints = [(i, j) for i, j in enumerate(JOINTS) if j in result.setup.exoskeleton.present_joints]
    phase_pct = 100.0 * result.phase
    fig = Figure(figsize=(7.5, 2.4 * len(joints)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(joints), 1, sharex=True))
    split = phase_pct[np.argmax(result.subphase == 2)] if np.any(result.subphase == 2) else None
    for ax, (i, joint) in zip(axes, joints, strict=True):
        ax.plot(phase_pct, result.tau_user_nm[-1, :, i], color="k", lw=1.2, label="true")
        ax.plot(phase_pct, found.tau_user_nm[-1, :, i], color="tab:red", lw=1.0, label="estimated")
        if split is not None:
            ax.axvline(split, color="0.5", ls="--", lw=0.8)
        ax.set_ylabel(f"{joint} (N m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title(
        f"patient torque, last step ({found.estimator} estimator; dashed: sub-phase switch)",
        fontsize=9,
    )
    axes[-1].set_xlabel("gait cycle (%)")
    fig.savefig(path, dpi=120)


def register(app: typer.Typer) -> None:
    """Add `estimate`."""
    app.command()(estimate)
