"""The control core's commands. Each module has a ``register`` function; nothing registers on
import, and every module imports the numerical code inside its commands, so ``--help`` stays
fast.

``backend.cli`` (the installed ``exotutor`` script) adds the sessions' and the server's
commands to :func:`build_core_app`'s application; ``python -m controller`` runs the core's
commands alone.
"""

import typer

from controller.cli import (
    estimate,
    gaitlab,
    hardware,
    oscillator,
    simulate,
    study,
    suggest,
    tick,
)
from controller.cli._app import ERR_CONSOLE, fail, new_app
from controller.cli.bench import new_bench_group

__all__ = ["ERR_CONSOLE", "build_core_app", "fail", "main", "register"]


def register(app: typer.Typer) -> None:
    """Add the core's commands to ``app``: simulate, estimate, gaitlab, can-check,
    oscillator, hip-assist, phase, study ..., suggest and bench ...."""
    bench_app = new_bench_group()
    app.add_typer(bench_app, name="bench")
    simulate.register(app)
    estimate.register(app)
    gaitlab.register(app)
    hardware.register(app, bench_app)
    oscillator.register(app)
    study.register(app)
    suggest.register(app)
    tick.register(bench_app)


def build_core_app() -> typer.Typer:
    """The application of the core's commands alone."""
    app = new_app()
    register(app)
    return app


def main() -> None:
    """Entry point of the core's commands alone."""
    build_core_app()(prog_name="exotutor")
