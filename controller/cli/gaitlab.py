"""``exotutor gaitlab TRIALS.toml [--out DIR] [--json]``: gait-lab analysis of recorded trials
(seed 002 §3.3): joint angles and EMG, strides, mean ± SD per condition.

Writes into DIR (default ``<TRIALS stem>_gaitlab`` in the current directory) one figure per
variable group, ``angles.png`` and ``emg.png`` (like seed 002 Figs. 10-13), the table of
per-condition summary values ``summary.csv``, the curves ``profiles.csv`` and, with
``compare``, ``differences.csv``; prints the tables, or with ``--json`` one JSON object
(:func:`controller.analysis.report.summary`, plus ``files``).
"""

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, JsonOption, fail
from controller.errors import ConfigError, ExotutorError

if TYPE_CHECKING:
    from controller.analysis.gaitlab import (
        Experiment,
        GaitLabResult,
    )


def _run(experiment: "Experiment") -> "GaitLabResult":
    """Analyse, with a progress bar over the trials on a terminal (stderr)."""
    from rich.progress import BarColumn, Progress, TextColumn

    from controller.analysis.gaitlab import analyse

    if not ERR_CONSOLE.is_terminal:
        return analyse(experiment)
    with Progress(
        TextColumn("importing trials"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        console=ERR_CONSOLE,
        transient=True,
    ) as progress:
        task = progress.add_task("trials", total=len(experiment.trials))
        return analyse(experiment, lambda done, _n: progress.update(task, completed=done))


def _write(result: "GaitLabResult", out: Path) -> dict[str, str]:
    """Every file of the analysis into ``out``: name -> path."""
    from controller.analysis.gaitlab import ANGLES, EMG
    from controller.analysis.plots import plot_group
    from controller.analysis.report import (
        write_differences_csv,
        write_profiles_csv,
        write_summary_csv,
    )

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot be created ({err.strerror})") from err
    files = {}
    for group in (ANGLES, EMG):
        if plot_group(result, group, out / f"{group}.png"):
            files[group] = str(out / f"{group}.png")
    write_summary_csv(result, out / "summary.csv")
    write_profiles_csv(result, out / "profiles.csv")
    files["summary"], files["profiles"] = str(out / "summary.csv"), str(out / "profiles.csv")
    if result.differences:
        write_differences_csv(result, out / "differences.csv")
        files["differences"] = str(out / "differences.csv")
    return files


def gaitlab(
    trials: Annotated[
        Path,
        typer.Argument(metavar="TRIALS.toml", help="TOML file of the trials and conditions."),
    ],
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for the plots and tables (default: <TRIALS>_gaitlab here)."),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Mean ± SD gait-cycle profiles of joint angles and EMG per condition (seed 002 §3.3)."""
    from controller.analysis.gaitlab import load_experiment
    from controller.analysis.report import summary

    folder = Path(f"{trials.stem}_gaitlab") if out is None else out
    try:
        result = _run(load_experiment(trials))
        files = _write(result, folder)
    except (ExotutorError, OSError) as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps({**summary(result), "files": files}))
        return
    _print(result, files)


def _fmt(x: float, spec: str = ".2f") -> str:
    return "-" if math.isnan(x) else format(x, spec)


def _print(result: "GaitLabResult", files: dict[str, str]) -> None:
    from rich.table import Table

    from controller.analysis.report import difference_rows, summary_rows

    console = Console()
    trials = Table(title="strides per trial (heel strikes from events, the file or the hip)")
    for col in ("trial", "condition", "from", "found", "discarded", "rejected", "kept"):
        trials.add_column(col, justify="left" if col in ("trial", "condition") else "right")
    for o in result.trials:
        s = o.selection
        trials.add_row(
            o.label,
            o.condition,
            f"{o.strides_from} ({o.heel_strikes})",
            *(str(n) for n in (s.found, s.discarded, s.rejected, s.kept)),
        )
    console.print(trials)
    rows = summary_rows(result)
    for name, cond in result.conditions.items():
        table = Table(title=f"{name}: {cond.strides} strides (°; EMG normalised)")
        for col in ("variable", "peak", "at (%)", "min", "at (%)", "ROM", "SD (mean)"):
            table.add_column(col, justify="left" if col == "variable" else "right")
        for row in rows:
            if row["condition"] == name:
                table.add_row(*_cells(row))
        console.print(table)
    if result.differences:
        a, b = result.experiment.compare or ("", "")
        diff = Table(title=f"B − A: B = {b}, A = {a}")
        for col in ("variable", "Δ peak", "Δ at (%)", "Δ ROM", "RMS", "largest", "at (%)"):
            diff.add_column(col, justify="left" if col == "variable" else "right")
        for col in ("SD A", "SD B", "B/A"):
            diff.add_column(col, justify="right")
        for row in difference_rows(result):
            diff.add_row(
                row["variable"],
                *(_fmt(v, ".0f" if "pct" in k else ".2f") for k, v in list(row.items())[1:]),
            )
        console.print(diff)
    for name, path in files.items():
        console.print(f"{name}: {path}", highlight=False)


def _cells(row: dict[str, Any]) -> list[str]:
    return [
        row["variable"],
        _fmt(row["peak"]),
        _fmt(row["peak_pct"], ".0f"),
        _fmt(row["min"]),
        _fmt(row["min_pct"], ".0f"),
        _fmt(row["rom"]),
        _fmt(row["variability"]),
    ]


def register(app: typer.Typer) -> None:
    """Add `gaitlab`."""
    app.command()(gaitlab)
