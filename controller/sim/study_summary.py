"""``summary.pdf`` of a cohort study: what it pools, said and kept apart.

A study's rows mix things a reader must not average together: active and passive patients,
each weight β of the assist-as-needed controllers, each impairment preset. And a grid
multiplies the fixed controller, which takes no weights, by every β: the rows are the same
run (their weight cells are empty), and counting them as runs makes the fixed controller look
better sampled than it is. So this page

* counts **distinct runs** (rows whose parameters are all equal are one run,
  :func:`distinct_runs`), and says how many duplicate rows it left out;
* groups the table by controller, participation, α, β and preset (:func:`group_key`), every
  figure with its unit (K_robot in N·m/rad);
* draws each controller and β in its own colour, each preset with its own marker, active
  patients filled and passive ones hollow, with a legend for each.

Controllers are named by their clinical names (:mod:`controller.control.names`) with the kind
beside them, as the results' ``controller`` column holds it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.control.names import clinical_name

IDENTITY_SKIP = ("run", "error")
"""Columns that differ between two rows of the same run (the run index) or are outcomes."""
MISSING = "—"


def _num(row: Mapping[str, Any], key: str) -> float:
    v = row.get(key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def actuated_mean(row: Mapping[str, Any], prefix: str) -> float:
    """Mean over the actuated joints of ``prefix.<joint>`` (or ``prefix.<joint>[i]``)."""
    joints = [j for j in ("hip", "knee", "ankle") if row.get(f"exoskeleton.modes.{j}") == "active"]
    values = []
    for j in joints:
        for key in (f"{prefix}.{j}", f"{prefix}.{j}[0]", f"{prefix}.{j}[1]"):
            v = _num(row, key)
            if math.isfinite(v):
                values.append(v)
    return float(np.mean(values)) if values else math.nan


def _identity(row: Mapping[str, Any], parameters: Sequence[str]) -> tuple[Any, ...]:
    return tuple(None if row.get(c) in (None, "") else row.get(c) for c in parameters)


def distinct_runs(
    rows: Sequence[Mapping[str, Any]], parameters: Sequence[str]
) -> tuple[list[Mapping[str, Any]], int]:
    """The rows with one per set of ``parameters`` (the first; an empty cell equals a
    missing one), and how many duplicates were left out."""
    seen: set[tuple[Any, ...]] = set()
    out: list[Mapping[str, Any]] = []
    for row in rows:
        key = _identity(row, parameters)
        if key not in seen:
            seen.add(key)
            out.append(row)
    return out, len(rows) - len(out)


def _weight(row: Mapping[str, Any], name: str) -> str:
    v = _num(row, name)
    return f"{v:g}" if math.isfinite(v) else MISSING


def group_key(row: Mapping[str, Any]) -> tuple[str, str, str, str, str]:
    """(controller, participation, α, β, preset): what the table never pools across."""
    return (
        str(row.get("controller", "")),
        str(row.get("participation", "") or MISSING),
        _weight(row, "alpha"),
        _weight(row, "beta"),
        str(row.get("preset", "") or MISSING),
    )


def _series(row: Mapping[str, Any]) -> str:
    beta = _weight(row, "beta")
    kind = str(row.get("controller", ""))
    return f"{clinical_name(kind)} [{kind}]" + (f", β {beta}" if beta != MISSING else "")


def write_summary_pdf(
    rows: Sequence[Mapping[str, Any]], path: str | Path, parameters: Sequence[str]
) -> int:
    """Two pages: the scatter plots, then the table of means per group. ``parameters``: the
    columns that make a run (the grid's axes). Returns the page count."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    ok_rows = [r for r in rows if not r.get("error")]
    identity = [c for c in parameters if c not in IDENTITY_SKIP]
    ok, duplicates = distinct_runs(ok_rows, identity)
    series = sorted({_series(r) for r in ok})
    colors = dict(zip(series, itertools.cycle([f"C{i}" for i in range(10)]), strict=False))
    presets = sorted({str(r.get("preset", "") or MISSING) for r in ok})
    markers = dict(zip(presets, itertools.cycle("os^Dv<>pP*"), strict=False))
    pages = 0
    with PdfPages(str(path)) as pdf:
        fig = Figure(figsize=(11.0, 6.0))
        ax1, ax2 = fig.subplots(1, 2)
        for r in ok:
            color = colors[_series(r)]
            passive = r.get("participation") == "passive"
            style = {
                "marker": markers[str(r.get("preset", "") or MISSING)],
                "edgecolors": color,
                "facecolors": "none" if passive else color,
                "alpha": 0.8,
            }
            ax1.scatter(
                [_num(r, "metrics.tau_robot_rms_nm")], [_num(r, "metrics.e_rms_deg")], **style
            )
            ax2.scatter(
                [actuated_mean(r, "patient_stiffness_mean_nm_per_rad")],
                [actuated_mean(r, "robot_stiffness_mean_nm_per_rad")],
                **style,
            )
        ax1.set_xlabel("robot torque RMS, actuated joints (N·m)")
        ax1.set_ylabel("E_RMS, actuated joints (deg)")
        ax1.set_title("tracking against assistance (seed 002 Table 10)", fontsize=10)
        ax2.set_xlabel("patient stiffness, mean of actuated joints (N·m/rad)\n← more impaired")
        ax2.set_ylabel("K_robot: robot stiffness, mean (N·m/rad)")
        ax2.set_title("assistance against impairment (Tables 7-8)", fontsize=10)
        for ax in (ax1, ax2):
            ax.grid(True, alpha=0.3)
        handles = [Line2D([], [], color=colors[s], marker="o", ls="", label=s) for s in series] + [
            Line2D([], [], color="grey", marker=markers[p], ls="", mfc="none", label=f"preset {p}")
            for p in presets
        ]
        handles += [
            Line2D([], [], color="grey", marker="o", ls="", label="active patient (filled)"),
            Line2D([], [], color="grey", marker="o", mfc="none", ls="", label="passive (hollow)"),
        ]
        if ok:
            fig.legend(handles=handles, loc="lower center", ncols=3, fontsize=7, frameon=False)
        failed = len(rows) - len(ok_rows)
        fig.suptitle(
            f"cohort study: {len(ok)} distinct runs"
            + (f" ({duplicates} duplicate rows counted once)" if duplicates else "")
            + (f", {failed} failed" if failed else "")
        )
        fig.tight_layout(rect=(0, 0.12 + 0.025 * math.ceil(len(handles) / 3), 1, 0.95))
        pdf.savefig(fig)
        pages += 1

        fig = Figure(figsize=(11.0, 8.5))
        ax = fig.subplots()
        ax.axis("off")
        groups: dict[tuple[str, str, str, str, str], list[Mapping[str, Any]]] = {}
        for r in ok:
            groups.setdefault(group_key(r), []).append(r)
        header = [
            "controller", "participation", "α (1/rad²)", "β (1/(N·m)²)", "preset", "runs",
            "E_RMS (deg)", "τ_robot RMS (N·m)", "K_robot (N·m/rad)",
        ]  # fmt: skip
        cells = []
        for (kind, participation, alpha, beta, preset), mine in sorted(groups.items()):
            cells.append(
                [
                    f"{clinical_name(kind)} [{kind}]",
                    participation,
                    alpha,
                    beta,
                    preset,
                    str(len(mine)),
                    _fmt_mean([_num(r, "metrics.e_rms_deg") for r in mine], 3),
                    _fmt_mean([_num(r, "metrics.tau_robot_rms_nm") for r in mine], 3),
                    _fmt_mean(
                        [actuated_mean(r, "robot_stiffness_mean_nm_per_rad") for r in mine], 1
                    ),
                ]
            )
        if cells:
            table = ax.table(cellText=cells[:40], colLabels=header, loc="upper center")
            table.auto_set_font_size(False)
            table.set_fontsize(7.5)
        ax.set_title(
            "means per controller, participation, weights and preset (last steps of each run)"
        )
        note = (
            "runs: distinct parameter sets"
            + (
                f"; {duplicates} duplicate rows (the same run, e.g. a controller without "
                "weights under several β) counted once"
                if duplicates
                else ""
            )
            + (f"; {len(cells) - 40} more groups in results.csv" if len(cells) > 40 else "")
            + ". α, β: the assist-as-needed weights (— where the controller has none)."
        )
        fig.text(0.05, 0.03, note, fontsize=8, color="#57606a")
        pdf.savefig(fig)
        pages += 1
    return pages


def _fmt_mean(values: Sequence[float], digits: int) -> str:
    finite = [v for v in values if math.isfinite(v)]
    return f"{np.mean(finite):.{digits}f}" if finite else MISSING
