"""The control core's commands. Each module registers its commands on :data:`app`.

``backend.cli`` composes these with the sessions' and server's commands into the installed
``exotutor`` script; ``python -m controller`` runs the core's commands alone.
"""

from __future__ import annotations

from controller.cli import (
    estimate,  # noqa: F401  (registers `estimate`)
    gaitlab,  # noqa: F401  (registers `gaitlab`)
    hardware,  # noqa: F401  (registers `can-check`, `bench loop`)
    oscillator,  # noqa: F401  (registers `oscillator`, `hip-assist`, `phase`)
    simulate,  # noqa: F401  (registers `simulate`)
    study,  # noqa: F401  (registers `study seed-table-10`, `study seed-5-2`)
    tick,  # noqa: F401  (registers `bench tick`)
)
from controller.cli._app import ERR_CONSOLE, app, fail

__all__ = ["ERR_CONSOLE", "app", "fail", "main"]


def main() -> None:
    """Entry point of the core's commands alone."""
    app(prog_name="exotutor")
