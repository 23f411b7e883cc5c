"""Reports of one session: a PDF for a person, CSV and JSON for a program.

* :func:`summary` / :func:`write_json`: the session, its patient (pseudonymous), per-joint
  means, parameter changes, safety events and the patient's progress, as one JSON object;
* :func:`write_metrics_csv`: one row per step, sub-phase and joint (``step_metrics``);
* :func:`write_telemetry_csv`: every stored frame, the raw columns (model convention, SI);
* :func:`write_pdf`: the two-page clinical report (:mod:`sessions.clinical_report`);
* :func:`figures` / :func:`write_technical_pdf`: the technical report, matplotlib pages (Agg,
  no display needed): summary and metrics table, joint angles against the reference, user and
  robot torque, robot stiffness over time, the patient's stiffness per sub-phase, parameter
  changes and safety events (grouped: a slider drag is one row, a limit reached at every step
  one row with its count), and the patient's progress across sessions.

Exports are **pseudonymous by default**: the patient appears by code only, without birth
year, body size, notes or the therapist's user name; ``identifiable=True`` adds them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import textwrap
from collections.abc import Iterator, Sequence
from datetime import datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from controller.control.names import clinical_name
from controller.model.conventions import JOINTS, model_rad_to_clinical_deg, model_rate_to_clinical
from sessions.clinical_units import (
    INTEGER_FIELDS,
    LoopClock,
    clinical_block,
    clinical_column_names,
)
from sessions.formatting import MISSING, format_number
from sessions.models import StepMetric, TherapySession
from sessions.outcomes import group_changes, group_events
from sessions.progress import (
    active_joints,
    patient_progress,
    present_joints,
    session_summary,
    step_series,
)
from sessions.repository import get_session, step_metrics, telemetry_chunk_count
from sessions.stepmetrics import METRIC_FIELDS
from sessions.telemetry import TelemetryTable, iter_chunks, read_telemetry, telemetry_columns

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FORMATS = ("pdf", "csv", "json")
CSV_TABLES = ("metrics", "telemetry")
METRIC_COLUMNS = ("step", "subphase", "joint", *METRIC_FIELDS)
JOINT_COLORS = {"hip": "tab:blue", "knee": "tab:green", "ankle": "tab:purple"}
"""One colour per joint on every page that compares joints."""
MAX_TABLE_ROWS = 30
"""Rows of a PDF table page; the JSON summary always lists everything."""


def _when(iso: str | None) -> str:
    """``2026-12-17 10:32:05 UTC`` from an ISO time (no microseconds on a page)."""
    if not iso:
        return MISSING
    return datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M:%S UTC")


def _iso(value: Any) -> str | None:
    return None if value is None else value.isoformat()


def _patient(session: TherapySession, identifiable: bool) -> dict[str, Any]:
    p = session.patient
    out: dict[str, Any] = {"code": p.code}
    if identifiable:
        out |= {
            "birth_year": p.birth_year,
            "affected_side": p.affected_side,
            "impairment_notes": p.impairment_notes,
            "height_m": p.height_m,
            "mass_kg": p.mass_kg,
        }
    return out


def summary(db: Session, session_id: int, *, identifiable: bool = False) -> dict[str, Any]:
    """The JSON summary of a session (its keys: docs/cli.md, "Sessions").

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    chunks = telemetry_chunk_count(db, session_id)
    return {
        "pseudonymous": not identifiable,
        "session": {
            "id": session.id,
            "state": session.state,
            "plant": session.plant,
            "exoskeleton_configuration": session.exoskeleton_configuration,
            "active_joints": list(active_joints(session.exoskeleton_configuration)),
            "controller_kind": session.controller_kind,
            "controller_name": clinical_name(session.controller_kind),
            "controller_params": session.controller_params,
            "preset": session.preset,
            "scenario": session.scenario,
            "created_at": _iso(session.created_at),
            "started_at": _iso(session.started_at),
            "ended_at": _iso(session.ended_at),
            "end_reason": session.end_reason,
            "software_version": session.software_version,
            "recorded_frames": session.recorded_frames,
            "dropped_frames": session.dropped_frames,
            "telemetry_chunks": chunks,
        },
        "patient": _patient(session, identifiable),
        "therapist": (session.therapist.username if identifiable and session.therapist else None),
        "metrics": {j: s.as_dict() for j, s in session_summary(db, session_id).joints.items()},
        "parameter_changes": [
            {
                "changed_at": _iso(c.changed_at),
                "t_s": c.t_s,
                "parameter": c.parameter,
                "old_value": c.old_value,
                "new_value": c.new_value,
                "reason": c.reason,
                "user": (c.user.username if identifiable and c.user else None),
            }
            for c in session.parameter_changes
        ],
        "safety_events": [
            {
                "t_s": e.t_s,
                "occurred_at": _iso(e.occurred_at),
                "kind": e.kind,
                "joint": e.joint,
                "value": e.value,
                "limit": e.limit,
                "message": e.message,
            }
            for e in session.safety_events
        ],
        "progress": patient_progress(db, session.patient).as_dict(),
    }


def write_json(db: Session, session_id: int, out: IO[str], *, identifiable: bool = False) -> None:
    """:func:`summary` as indented JSON."""
    json.dump(summary(db, session_id, identifiable=identifiable), out, indent=2)
    out.write("\n")


def write_metrics_csv(db: Session, session_id: int, out: IO[str]) -> int:
    """The per-step metrics, one row per step, sub-phase and joint; returns the row count.

    Raises:
        NotFoundError: no such session.
    """
    get_session(db, session_id)
    writer = csv.writer(out)
    writer.writerow(METRIC_COLUMNS)
    rows: list[StepMetric] = step_metrics(db, session_id)
    for m in rows:
        writer.writerow(["" if (v := getattr(m, c)) is None else v for c in METRIC_COLUMNS])
    return len(rows)


def iter_telemetry_csv(db: Session, session_id: int) -> Iterator[str]:
    """The telemetry CSV piece by piece (a header, then one piece per stored chunk): constant
    memory however long the session.

    The stored columns come first, under their recorded names (the counters ``step``,
    ``tick``, ``subphase`` as integers), then the clinical block of
    :mod:`sessions.clinical_units` (``t_ns``, ``phase_pct``, ``{joint}_deg`` …): the screen's
    and the report's units, appended so that readers of the old columns are unaffected.

    Raises:
        NotFoundError: no such session (before the first piece).
    """
    session = get_session(db, session_id)
    columns = telemetry_columns(db, session_id)
    joints = present_joints(session.exoskeleton_configuration)
    extra = clinical_column_names(joints)
    counters = {columns.index(c) for c in INTEGER_FIELDS if c in columns}

    def cell(i: int, v: float) -> str:
        if i in counters and math.isfinite(v):
            return str(int(v))
        return f"{v:.7g}"

    def pieces() -> Iterator[str]:
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow([*columns, *extra])
        yield buffer.getvalue()
        clock = LoopClock()
        for rows in iter_chunks(db, session_id):
            block = clinical_block(rows, columns, joints, clock)
            added = [block[name] for name in extra]
            buffer.seek(0)
            buffer.truncate()
            for n, row in enumerate(rows.tolist()):
                stored = [cell(i, v) for i, v in enumerate(row)]
                clinical = [str(int(added[0][n]))] + [f"{a[n]:.7g}" for a in added[1:]]
                writer.writerow(stored + clinical)
            yield buffer.getvalue()

    return pieces()


def write_telemetry_csv(db: Session, session_id: int, out: IO[str]) -> int:
    """Every stored telemetry frame with the recorded column names; returns the row count.

    Raises:
        NotFoundError: no such session.
    """
    lines = 0
    for piece in iter_telemetry_csv(db, session_id):
        out.write(piece)
        lines += piece.count("\n")
    return lines - 1


# -- the PDF ---------------------------------------------------------------------------------


def _new_figure(title: str, rows: int = 1, cols: int = 1) -> tuple[Figure, NDArray[Any]]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.27, 11.69))  # A4 portrait, inches
    # Fixed margins: a layout engine would draw every page once more just to measure it.
    fig.subplots_adjust(left=0.11, right=0.97, top=0.93, bottom=0.07, hspace=0.28, wspace=0.3)
    axes = fig.subplots(rows, cols, squeeze=False)
    fig.suptitle(title, fontsize=14, fontweight="bold")
    return fig, axes


MAX_SCATTER_POINTS = 12_000
"""Points per series on the stiffness-over-time page."""
MAX_STEP_LINES = 40
"""Steps drawn one by one on the angles page (the last ones): a thousand lines would take
seconds to draw and show nothing the mean and the band do not."""


def _by_step(table: TelemetryTable, values: NDArray[np.floating]) -> list[tuple[NDArray, NDArray]]:
    """(phase %, values) of each of the last :data:`MAX_STEP_LINES` recorded steps."""
    step = table.column("step")
    phase = table.column("phase") * 100.0
    return [(phase[step == s], values[step == s]) for s in np.unique(step)[-MAX_STEP_LINES:]]


def _mean_by_tick(
    table: TelemetryTable, values: NDArray[np.floating]
) -> tuple[NDArray, NDArray, NDArray]:
    """Phase %, mean and standard deviation across steps at each tick of the swing (one pass
    of bin counts: a long session has a hundred thousand frames)."""
    tick = table.column("tick").astype(int)
    phase = table.column("phase") * 100.0
    ticks, first, index = np.unique(tick, return_index=True, return_inverse=True)
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values)
    n = np.bincount(index[ok], minlength=len(ticks)).astype(float)
    total = np.bincount(index[ok], weights=values[ok], minlength=len(ticks))
    squares = np.bincount(index[ok], weights=values[ok] ** 2, minlength=len(ticks))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, total / n, np.nan)
        std = np.where(n > 0, np.sqrt(np.maximum(squares / n - mean * mean, 0.0)), np.nan)
    return phase[first], mean, std


def _fmt(v: Any, digits: int = 3) -> str:
    """A table cell: a number as :func:`~sessions.formatting.format_number` writes it, a
    parameter's list of numbers in brackets, anything else as text."""
    if v is None or isinstance(v, float):
        return format_number(v, digits)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"
    return str(v)


def _summary_page(info: dict[str, Any]) -> Figure:
    fig, axes = _new_figure(f"Session {info['session']['id']} — summary")
    ax = axes[0, 0]
    ax.axis("off")
    s, p = info["session"], info["patient"]
    lines = [
        f"Patient: {p['code']}"
        + (
            ""
            if info["pseudonymous"]
            else f"   born {p.get('birth_year')}, affected side {p.get('affected_side')}"
        ),
        f"State: {s['state']}" + (f" ({s['end_reason']})" if s["end_reason"] else ""),
        f"Started: {_when(s['started_at'])}    Ended: {_when(s['ended_at'])}",
        f"Plant: {s['plant']}    Exoskeleton: {s['exoskeleton_configuration']} (active: {', '.join(s['active_joints'])})",
        *textwrap.wrap(
            f"Controller: {s['controller_name']} ({s['controller_kind']}) "
            f"{json.dumps(s['controller_params'])}",
            95,
            subsequent_indent="    ",
        ),
        f"Preset: {s['preset'] or MISSING}    Software: {s['software_version']}",
        f"Telemetry: {s['recorded_frames']} frames in {s['telemetry_chunks']} chunks, {s['dropped_frames']} dropped",
        f"Parameter changes: {len(info['parameter_changes'])}    Safety events: {len(info['safety_events'])}",
        "Export: pseudonymous (code only)" if info["pseudonymous"] else "Export: IDENTIFIABLE",
    ]
    if not info["pseudonymous"] and p.get("impairment_notes"):
        lines.append(f"Notes: {p['impairment_notes']}")
    ax.text(
        0.0,
        1.0,
        "\n".join(lines),
        va="top",
        family="monospace",
        fontsize=8.5,
        transform=ax.transAxes,
    )
    header = [
        "joint",
        "steps",
        "E_RMS\n(deg)",
        "τ_user RMS\n(N m)",
        "τ_robot RMS\n(N m)",
        "K_robot\n(N m/rad)",
        "K_patient sp1\n(N m/rad)",
        "K_patient sp2\n(N m/rad)",
    ]
    cells = [
        [
            j,
            str(m["steps"]),
            _fmt(m["e_rms_deg"]),
            _fmt(m["tau_user_rms_nm"]),
            _fmt(m["tau_robot_rms_nm"]),
            _fmt(m["robot_stiffness_nm_per_rad"]),
            _fmt(m["patient_stiffness_by_subphase_nm_per_rad"][0]),
            _fmt(m["patient_stiffness_by_subphase_nm_per_rad"][1]),
        ]
        for j, m in info["metrics"].items()
    ]
    ax.text(
        0.0,
        0.72,
        "Metrics: means over the session's steps (seed 002 eqs. 5.1-5.3 per step)",
        fontweight="bold",
        transform=ax.transAxes,
    )
    if cells:
        table = ax.table(cellText=cells, colLabels=header, loc="center", bbox=(0.0, 0.5, 1.0, 0.2))
        table.auto_set_font_size(False)
        table.set_fontsize(7.5)
    else:
        ax.text(0.0, 0.68, "no step metrics recorded", transform=ax.transAxes)
    return fig


def _angles_page(session_id: int, table: TelemetryTable, joints: Sequence[str]) -> Figure:
    fig, axes = _new_figure(f"Session {session_id} — joint angles vs reference", len(joints), 1)
    q = model_rad_to_clinical_deg(table.joint("q_rad"))
    q_d = model_rad_to_clinical_deg(table.joint("q_desired_rad"))
    for ax, joint in zip(axes[:, 0], joints, strict=True):
        i = JOINTS.index(joint)
        for n, (phase, values) in enumerate(_by_step(table, q[:, i])):
            ax.plot(
                phase,
                values,
                color="tab:blue",
                alpha=0.15,
                lw=0.7,
                label="each step" if n == 0 else None,
            )
        ph, mean, _ = _mean_by_tick(table, q[:, i])
        ax.plot(ph, mean, color="tab:blue", lw=2.0, label="measured, mean")
        ph, ref, _ = _mean_by_tick(table, q_d[:, i])
        ax.plot(ph, ref, color="black", ls="--", lw=1.5, label="reference")
        ax.set_ylabel(f"{joint} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("gait phase (%), swing")
    return fig


def _torque_page(
    session_id: int, table: TelemetryTable, series: dict[str, Any], joints: Sequence[str]
) -> Figure:
    fig, axes = _new_figure(f"Session {session_id} — user and robot torque", len(joints), 2)
    tau_r = model_rate_to_clinical(table.joint("tau_robot_nm"))
    tau_u = model_rate_to_clinical(table.joint("tau_user_estimate_nm"))
    for row, joint in enumerate(joints):
        i = JOINTS.index(joint)
        ax = axes[row, 0]
        for values, color, label in (
            (tau_r[:, i], "tab:red", "robot"),
            (tau_u[:, i], "tab:green", "user (estimate)"),
        ):
            ph, mean, std = _mean_by_tick(table, values)
            if np.all(np.isnan(mean)):
                continue
            ax.plot(ph, mean, color=color, lw=1.8, label=f"{label}, mean")
            ax.fill_between(ph, mean - std, mean + std, color=color, alpha=0.2)
        ax.set_ylabel(f"{joint} torque (N m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[row, 1]
        s = series.get(joint)
        if s is not None and len(s.step):
            ax.plot(s.step, s.tau_robot_rms_nm, "o-", ms=2.5, color="tab:red", label="τ_robot RMS")
            if np.any(np.isfinite(s.tau_user_rms_nm)):
                ax.plot(
                    s.step, s.tau_user_rms_nm, "o-", ms=2.5, color="tab:green", label="τ_user RMS"
                )
        ax.set_ylabel("RMS per step (N m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("gait phase (%), swing")
    axes[-1, 1].set_xlabel("step")
    return fig


def _stiffness_page(session_id: int, table: TelemetryTable, joints: Sequence[str]) -> Figure:
    fig, axes = _new_figure(f"Session {session_id} — robot stiffness over time", 2, 1)
    # every frame of a long session is a hundred thousand markers (seconds in the PDF); a
    # regular subset of at most MAX_SCATTER_POINTS looks the same
    every = max(1, len(table) // MAX_SCATTER_POINTS)
    k = table.joint("robot_stiffness_nm_per_rad")[::every]
    b = table.joint("robot_damping_nms_per_rad")[::every]
    t = table.column("t_s")[::every]
    for joint in joints:
        i = JOINTS.index(joint)
        axes[0, 0].plot(t, k[:, i], ".", ms=1.5, label=joint, color=JOINT_COLORS[joint])
        axes[1, 0].plot(t, b[:, i], ".", ms=1.5, label=joint, color=JOINT_COLORS[joint])
    axes[0, 0].set_ylabel("K_robot (N m/rad)")
    axes[1, 0].set_ylabel("B_robot (N m s/rad)")
    axes[1, 0].set_xlabel("session time (s); gaps are stance phases")
    for ax in axes[:, 0]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def _patient_page(session: TherapySession, series: dict[str, Any], joints: Sequence[str]) -> Figure:
    source = "drawn by the simulator" if session.plant == "sim" else "estimated"
    fig, axes = _new_figure(
        f"Session {session.id} — patient stiffness per sub-phase ({source})", len(joints), 1
    )
    for ax, joint in zip(axes[:, 0], joints, strict=True):
        s = series.get(joint)
        if s is not None and np.any(np.isfinite(s.patient_stiffness_nm_per_rad)):
            for sub, (marker, color) in enumerate((("o", "tab:purple"), ("s", "tab:orange"))):
                k = s.patient_stiffness_nm_per_rad[:, sub]
                ax.plot(s.step, k, marker, ms=3, color=color, label=f"sub-phase {sub + 1}")
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no estimate recorded", ha="center", transform=ax.transAxes)
        ax.set_ylabel(f"{joint} K_patient (N m/rad)")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("step")
    return fig


def _table_pages(session: TherapySession, identifiable: bool) -> list[Figure]:
    """Parameter changes and safety events, grouped (:func:`sessions.outcomes.group_changes`,
    :func:`sessions.outcomes.group_events`): a slider drag is one row, a limit brushed at every
    step one row with its count, and a change to the same value none. MAX_TABLE_ROWS rows a page.
    """
    changes = [
        [
            _span(g.first_t_s, g.last_t_s),
            g.parameter,
            _fmt(g.old_value),
            _fmt(g.new_value),
            str(g.count),
            (g.user or "") if identifiable else "",
            g.reason[:30],
        ]
        for g in group_changes(session.parameter_changes, identifiable=identifiable)
    ]
    events = [
        [
            _span(g.first_t_s, g.last_t_s),
            g.kind,
            g.joint or MISSING,
            str(g.count),
            _fmt(g.worst_value),
            _fmt(g.limit),
            g.message[:40],
        ]
        for g in group_events(session.safety_events)
    ]
    sections = [
        (
            "Parameter changes",
            ["t (s)", "parameter", "from", "to", "changes", "user", "reason"],
            changes,
        ),
        (
            "Safety events",
            ["t (s)", "kind", "joint", "times", "worst value", "limit", "message"],
            events,
        ),
    ]
    pages: list[Figure] = []
    for title, header, rows in sections:
        chunks = [rows[i : i + MAX_TABLE_ROWS] for i in range(0, len(rows), MAX_TABLE_ROWS)] or [[]]
        for n, chunk in enumerate(chunks):
            part = f" ({n + 1}/{len(chunks)})" if len(chunks) > 1 else ""
            fig, axes = _new_figure(f"Session {session.id} — {title.lower()}{part}")
            ax = axes[0, 0]
            ax.axis("off")
            if chunk:
                height = min(0.95, 0.03 * (len(chunk) + 1))
                table = ax.table(
                    cellText=chunk,
                    colLabels=header,
                    loc="upper center",
                    bbox=(0.0, 0.98 - height, 1.0, height),
                )
                table.auto_set_font_size(False)
                table.set_fontsize(7)
            else:
                ax.text(0.0, 0.95, f"no {title.lower()} in this session", transform=ax.transAxes)
            pages.append(fig)
    return pages


def _span(first: float | None, last: float | None) -> str:
    """``12.3`` or ``12.3-15.0``: when one change or a run of them happened, s."""
    if first is None:
        return MISSING
    if last is None or abs(last - first) < 0.05:
        return f"{first:.1f}"
    return f"{first:.1f}-{last:.1f}"


def _progress_page(
    session_id: int, progress: dict[str, Any], joints: Sequence[str], active: Sequence[str]
) -> Figure:
    from sessions.clinical_report import date_axis

    metrics = (
        ("e_rms_deg", "E_RMS (deg)"),
        ("tau_user_rms_nm", "τ_user RMS (N m)"),
        ("tau_robot_rms_nm", "τ_robot RMS (N m)"),
        ("robot_stiffness_nm_per_rad", "K_robot (N m/rad)"),
    )
    fig, axes = _new_figure(
        f"Patient {progress['patient']} — progress across sessions", len(metrics), 1
    )
    sessions = [s for s in progress["sessions"] if s["started_at"]]
    when = [datetime.fromisoformat(s["started_at"]) for s in sessions]
    for ax, (metric, label) in zip(axes[:, 0], metrics, strict=True):
        for joint in active if metric.startswith(("tau_robot", "robot_")) else joints:
            values = [
                np.nan if (j := s["joints"].get(joint)) is None or j[metric] is None else j[metric]
                for s in sessions
            ]
            if not np.any(np.isfinite(values)):
                continue
            line = ax.plot(when, values, "o-", ms=4, label=joint, color=JOINT_COLORS[joint])[0]
            mine = [k for k, s in enumerate(sessions) if s["session_id"] == session_id]
            for k in mine:
                ax.plot([when[k]], [values[k]], "o", ms=10, mfc="none", mec=line.get_color())
            slope = progress["trend_per_week"].get(joint, {}).get(metric)
            if slope is not None:
                line.set_label(f"{joint} ({slope:+.3g}/week)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if when:
            date_axis(ax, when)
        if ax.lines:
            ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel(f"session start (circled: session {session_id})")
    return fig


def figures(db: Session, session_id: int, *, identifiable: bool = False) -> list[Figure]:
    """The report's pages as matplotlib figures (the PDF saves them; tests view them).

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    info = summary(db, session_id, identifiable=identifiable)
    table = read_telemetry(db, session_id)
    series = step_series(db, session_id)
    joints = present_joints(session.exoskeleton_configuration)
    active = active_joints(session.exoskeleton_configuration)
    pages = [_summary_page(info)]
    if len(table):
        pages += [
            _angles_page(session_id, table, joints),
            _torque_page(session_id, table, series, joints),
            _stiffness_page(session_id, table, active),
        ]
    pages.append(_patient_page(session, series, joints))
    pages += _table_pages(session, identifiable)
    pages.append(_progress_page(session_id, info["progress"], joints, active))
    return pages


def write_technical_pdf(
    db: Session, session_id: int, path: str | Path | IO[bytes], *, identifiable: bool = False
) -> int:
    """Write the technical report (every page above); returns the page count.

    Raises:
        NotFoundError: no such session.
    """
    from matplotlib.backends.backend_pdf import PdfPages

    pages = figures(db, session_id, identifiable=identifiable)
    if isinstance(path, str | Path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    info = {"Title": f"exotutor session {session_id}, technical", "Creator": "exotutor"}
    with PdfPages(path, metadata=info) as pdf:
        for fig in pages:
            pdf.savefig(fig)
    return len(pages)


def write_pdf(
    db: Session,
    session_id: int,
    path: str | Path | IO[bytes],
    *,
    identifiable: bool = False,
    technical: bool = False,
) -> int:
    """Write the clinical report (two pages, :mod:`sessions.clinical_report`), or with
    ``technical`` the technical one; returns the page count.

    Raises:
        NotFoundError: no such session.
    """
    if technical:
        return write_technical_pdf(db, session_id, path, identifiable=identifiable)
    from sessions import clinical_report

    return clinical_report.write_pdf(db, session_id, path)
