"""How long ``exotutor --help`` and every command's ``--help`` take, as a user starts them.

Used by ``exotutor bench help``. Each help is a fresh process of the installed command (the
interpreter's start, the imports, the help text), run a few times; the figure is the median
wall time per command. The interpreter's own start (``python -c pass``) is measured in the
same run, so a loaded machine shows in both and the difference is ours.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def command_paths(root: Any, path: list[str] | None = None) -> list[list[str]]:
    """Every command and group under the click command ``root``, as argument lists (``[]``:
    the root itself). The caller hands the root over (``ctx.find_root().command``): the
    control core does not import the server that adds its own commands to it."""
    path = path or []
    out = [path]
    for name, sub in getattr(root, "commands", {}).items():
        out += command_paths(sub, [*path, name])
    return out


def _median_wall_s(argv: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run(argv, capture_output=True, check=True, timeout=60)
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]


def bench_help(root: Any, repeats: int = 3) -> dict[str, float]:
    """Median wall time (s) of each command's ``--help`` under ``root`` (key: the command,
    ``exotutor`` for the root), plus ``python_start_s``, ``max_s`` and ``commands``."""
    exe = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))
    out = {"python_start_s": _median_wall_s([sys.executable, "-c", "pass"], repeats)}
    for path in command_paths(root):
        out[" ".join(["exotutor", *path])] = _median_wall_s([exe, *path, "--help"], repeats)
    helps = [v for k, v in out.items() if k.startswith("exotutor")]
    return out | {"max_s": max(helps), "commands": float(len(helps))}
