"""``exotutor bench ...``: the group that benchmark commands register on."""

import typer


def new_bench_group() -> typer.Typer:
    """The empty ``bench`` group; :func:`controller.cli.register` adds it and its commands."""
    return typer.Typer(
        no_args_is_help=True,
        help="Benchmarks of the live system (timings of the real-time loop, the tick ...).",
    )
