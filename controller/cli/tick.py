"""``exotutor bench tick``: one MPC control tick against its 5 ms (and 1 ms) budget."""

from __future__ import annotations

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
    """Time the MPC tick in a closed-loop run, with scipy.optimize.minimize as the baseline."""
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


def register(bench_app: typer.Typer) -> None:
    """Add `tick`."""
    bench_app.command("tick")(tick)
