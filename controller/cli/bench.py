"""``exotutor bench ...``: the group that benchmark commands register on.

A command module adds its benchmark with ``@bench_app.command("NAME")``; importing this
module registers the group itself on the main application.
"""

from __future__ import annotations

import typer

from controller.cli._app import app

bench_app = typer.Typer(
    no_args_is_help=True,
    help="Benchmarks of the live system (timings of the real-time loop, the tick ...).",
)
app.add_typer(bench_app, name="bench")
