"""``exotutor bench tick``: one MPC control tick against its 5 ms (and 1 ms) budget; ``exotutor
bench help``: how long every ``--help`` takes (the command line must answer at once)."""

import json
from typing import Annotated

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ExotutorError


def tick(
    steps: Annotated[int, typer.Option(min=2, max=500, help="Simulated steps to time.")] = 20,
    exoskeleton: Annotated[
        str, typer.Option(help="Configuration whose active joints the MPC drives.")
    ] = "knee",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Time the MPC tick in a closed-loop run, with SciPy (and CasADi) as the baselines."""
    import os

    # One BLAS thread: on a loaded machine a second one spins for a core that is busy and
    # made SciPy's solve (BLAS inside) 1-25x slower from run to run. Set before NumPy loads.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from rich.table import Table

    from controller.bench.tick import bench_tick

    try:
        with ERR_CONSOLE.status("timing MPC ticks…"):
            out = bench_tick(steps, exoskeleton)
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(out))
        return
    table = Table(title=f"MPC tick, exoskeleton {exoskeleton}")
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key, value in out.items():
        table.add_row(key, f"{value:.4g}")
    Console().print(table)


def help_times(
    ctx: typer.Context,
    repeats: Annotated[int, typer.Option(min=1, max=20, help="Runs per command.")] = 3,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Time `exotutor --help` and every command's --help, each a fresh process (target < 0.5 s)."""
    from rich.table import Table

    from controller.bench.help import bench_help

    with ERR_CONSOLE.status("timing every --help…"):
        out = bench_help(ctx.find_root().command, repeats)
    if as_json:
        typer.echo(json.dumps(out))
        return
    table = Table(title="--help, median wall time of a fresh process")
    table.add_column("command")
    table.add_column("s", justify="right")
    for key, value in out.items():
        table.add_row(key, f"{value:.3f}" if key != "commands" else f"{value:.0f}")
    Console().print(table)


def register(bench_app: typer.Typer) -> None:
    """Add `tick` and `help`."""
    bench_app.command("tick")(tick)
    bench_app.command("help")(help_times)
