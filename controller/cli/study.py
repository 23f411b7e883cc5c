"""``exotutor study``: the seed's studies re-run in simulation, ours next to the seed's, and
cohort studies over a grid file (``study run``, :mod:`controller.sim.cohort`)."""

import json
from collections.abc import Callable
from pathlib import Path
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
    cost: Annotated[
        str, typer.Option(help="MPC formulation: seed (eq. 6.3 as the seed ran it) or assist.")
    ] = "seed",
    damping: Annotated[
        float, typer.Option(help="Robot damping of every trial, N m s/rad (the seed's: 0).")
    ] = 0.0,
) -> None:
    """Seed 002 Table 10: knee MPC vs fixed K = 80 and K = 20, active and passive patient."""
    from controller.sim.studies import markdown_table_10
    from controller.sim.studies import seed_table_10 as study

    out = _run(study, steps=steps, seed=seed, cost=cost, damping_nms_per_rad=damping)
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


def run(
    grid: Annotated[
        Path,
        typer.Argument(help="Grid file (TOML): lists, and optional sample and scenario tables."),
    ],
    executor: Annotated[
        str, typer.Option(help="local (this machine) or dask (Dask distributed).")
    ] = "local",
    workers: Annotated[
        int,
        typer.Option(
            help="Worker processes (local), or LocalCluster workers (dask, no --scheduler)."
        ),
    ] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(help="A Dask scheduler's address, e.g. tcp://10.0.0.5:8786 (dask only)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Output folder (default: study-<grid file name>).")
    ] = None,
) -> None:
    """A cohort study: every run of a grid, one row each in DIR/results.csv (and .parquet),
    plots in DIR/summary.pdf."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from controller.sim.cohort import load_grid, run_count, run_study, write_study

    folder = out if out is not None else Path(f"study-{grid.stem}")
    try:
        parsed = load_grid(grid)
        total = run_count(parsed)
        started = time.perf_counter()
        with Progress(
            "simulating",
            BarColumn(),
            MofNCompleteColumn(),
            "runs",
            TimeRemainingColumn(),
            console=ERR_CONSOLE,
            transient=True,
            disable=not ERR_CONSOLE.is_terminal,
        ) as bar:
            task = bar.add_task("study", total=total)
            rows = run_study(
                parsed,
                executor=executor,
                workers=workers,
                scheduler=scheduler,
                progress=lambda done, _total: bar.update(task, completed=done),
            )
        elapsed = time.perf_counter() - started
        files = write_study(rows, folder)
    except ExotutorError as err:
        raise fail(err) from None
    failed = sum(1 for r in rows if r.get("error"))
    ERR_CONSOLE.print(
        f"{len(rows)} runs ({failed} failed) in {elapsed:.1f} s on {executor} "
        f"({workers} worker{'s' if workers != 1 else ''})",
        highlight=False,
    )
    typer.echo(str(files.csv))
    if files.parquet is not None:
        typer.echo(str(files.parquet))
    else:
        ERR_CONSOLE.print("no Parquet file: pip install 'exotutor[research]' (pyarrow)")
    typer.echo(str(files.pdf))


def register(app: typer.Typer) -> None:
    """Add `run`, `seed-5-2`, `seed-table-10`."""
    study_app = typer.Typer(
        no_args_is_help=True,
        help="Cohort studies over a grid, and the seed's studies re-run in simulation.",
    )
    app.add_typer(study_app, name="study")
    study_app.command("seed-table-10")(seed_table_10)
    study_app.command("seed-5-2")(seed_5_2)
    study_app.command("run")(run)
