"""What a gait-lab experiment reports: the per-condition summary values, the differences
and the profiles, as rows for a person (the CLI's tables), as JSON (:func:`summary`) and as
CSV for a program (a spreadsheet, R, MATLAB).

* :func:`summary_rows` / ``summary.csv``: one row per condition and variable: strides, peak
  and its timing, minimum and its timing, range, stride-to-stride variability (SD averaged
  over the cycle);
* :func:`difference_rows`: one row per variable of the compared conditions (B − A);
* ``profiles.csv``: the 101-point mean and SD curves, one row per condition, variable and
  point of the cycle (long format).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from controller.analysis.gaitlab import GaitLabResult
from controller.analysis.strides import CYCLE_PCT

SUMMARY_COLUMNS = (
    "condition",
    "variable",
    "group",
    "strides",
    "peak",
    "peak_pct",
    "min",
    "min_pct",
    "rom",
    "variability",
)
DIFFERENCE_COLUMNS = (
    "variable",
    "peak_diff",
    "peak_pct_diff",
    "rom_diff",
    "rms_diff",
    "largest_diff",
    "largest_diff_pct",
    "variability_a",
    "variability_b",
    "variability_ratio",
)


def summary_rows(result: GaitLabResult) -> list[dict[str, Any]]:
    """One row (:data:`SUMMARY_COLUMNS`) per condition and variable, in file order."""
    return [
        {
            "condition": name,
            "variable": var,
            "group": cond.groups[var],
            "strides": p.strides,
            "peak": p.peak,
            "peak_pct": p.peak_pct,
            "min": p.minimum,
            "min_pct": p.minimum_pct,
            "rom": p.rom,
            "variability": p.variability,
        }
        for name, cond in result.conditions.items()
        for var, p in cond.profiles.items()
    ]


def difference_rows(result: GaitLabResult) -> list[dict[str, Any]]:
    """One row (:data:`DIFFERENCE_COLUMNS`) per variable of the compared conditions, B − A."""
    return [
        {
            "variable": var,
            "peak_diff": d.b.peak - d.a.peak,
            "peak_pct_diff": d.b.peak_pct - d.a.peak_pct,
            "rom_diff": d.b.rom - d.a.rom,
            "rms_diff": d.rms,
            "largest_diff": d.largest,
            "largest_diff_pct": d.largest_pct,
            "variability_a": d.a.variability,
            "variability_b": d.b.variability,
            "variability_ratio": d.variability_ratio,
        }
        for var, d in result.differences.items()
    ]


def _write(path: Path, columns: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def write_summary_csv(result: GaitLabResult, path: Path) -> None:
    """``summary.csv``: :func:`summary_rows` (NaN where a condition has a single stride)."""
    _write(path, SUMMARY_COLUMNS, summary_rows(result))


def write_differences_csv(result: GaitLabResult, path: Path) -> None:
    """``differences.csv``: :func:`difference_rows`."""
    _write(path, DIFFERENCE_COLUMNS, difference_rows(result))


def write_profiles_csv(result: GaitLabResult, path: Path) -> None:
    """``profiles.csv``: condition, variable, gait_cycle_pct, mean, sd (101 rows each)."""
    rows = [
        {"condition": name, "variable": var, "gait_cycle_pct": pct, "mean": m, "sd": s}
        for name, cond in result.conditions.items()
        for var, p in cond.profiles.items()
        for pct, m, s in zip(CYCLE_PCT.tolist(), p.mean.tolist(), p.sd.tolist(), strict=True)
    ]
    _write(path, ("condition", "variable", "gait_cycle_pct", "mean", "sd"), rows)


def _number(x: float, digits: int = 4) -> float | None:
    """A JSON number (None for NaN, which JSON cannot hold)."""
    return None if math.isnan(x) else round(float(x), digits)


def _curve(values: Iterable[float]) -> list[float | None]:
    return [_number(v) for v in values]


def summary(result: GaitLabResult) -> dict[str, Any]:
    """The JSON of ``exotutor gaitlab --json``.

    ``{"conditions": {name: {"strides", "variables": {var: {"mean": [101], "sd": [101],
    "peak", "peak_pct", "rom"}}}}, "trials": [...], "comparison": {...} | null}``. An SD is
    null where a condition has a single stride; ``trials`` says, per trial, where its heel
    strikes came from and how many strides were found, discarded, rejected and kept;
    ``comparison`` (with ``compare``) holds ``a``, ``b`` and per variable the curves ``diff``
    (B − A) and ``pooled_sd`` with the values of :func:`difference_rows`.
    """
    conditions = {
        name: {
            "strides": c.strides,
            "variables": {
                var: {
                    "mean": _curve(p.mean),
                    "sd": _curve(p.sd),
                    "peak": _number(p.peak),
                    "peak_pct": _number(p.peak_pct),
                    "rom": _number(p.rom),
                }
                for var, p in c.profiles.items()
            },
        }
        for name, c in result.conditions.items()
    }
    trials = [
        {
            "trial": o.label,
            "condition": o.condition,
            "strides_from": o.strides_from,
            "heel_strikes": o.heel_strikes,
            "strides_found": o.selection.found,
            "discarded": o.selection.discarded,
            "rejected": o.selection.rejected,
            "kept": o.selection.kept,
        }
        for o in result.trials
    ]
    comparison = None
    if result.experiment.compare is not None:
        a, b = result.experiment.compare
        variables = {}
        for row in difference_rows(result):
            d = result.differences[row["variable"]]
            values = {k: _number(v) for k, v in row.items() if k != "variable"}
            variables[row["variable"]] = {
                "diff": _curve(d.diff),
                "pooled_sd": _curve(d.pooled_sd),
                **values,
            }
        comparison = {"a": a, "b": b, "variables": variables}
    return {"conditions": conditions, "trials": trials, "comparison": comparison}
