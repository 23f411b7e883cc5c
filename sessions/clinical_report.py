"""The clinical report of one session: two A4 pages for the patient's file.

Page 1, *the session*: who, when, how long; the settings in plain words; steps, cadence,
distance, walking time, assistance and the patient's effort; the tracking error per joint
against the patient's earlier sessions; and the gait cycle of each joint, heel strike to heel
strike, over the normal band of the packaged reference subject (Falisse et al. 2019, mean ±
1 SD, :func:`controller.model.gait.load_normative_cycle`).

Page 2, *over the session and across sessions*: assistance and effort step by step with the
changes of guidance/effort and the safety stops marked; the safety events summarised (one
line per kind and joint, :func:`sessions.outcomes.group_events`); the trend against earlier
sessions by date; the therapist's notes and sign-off.

Everything else (every parameter change, every event, the raw plots) is the technical report
(:func:`sessions.reports.write_technical_pdf`). The page count never depends on the session's
length: plots are drawn from per-phase bins and per-step values, never one line per step,
and the tables are bounded (:data:`MAX_EVENT_ROWS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from controller.model.conventions import JOINTS, model_rad_to_clinical_deg
from controller.model.gait import load_normative_cycle
from sessions.formatting import MISSING, format_number
from sessions.models import TherapySession
from sessions.outcomes import (
    EventGroup,
    SessionOutcome,
    duration_words,
    earlier_outcomes,
    group_changes,
    group_events,
    session_outcome,
    settings_in_words,
    stiffness_ceiling,
    without_assistance,
)
from sessions.page_text import POINTS_PER_INCH, fit, text_width_pt, wrap
from sessions.progress import JointSeries, active_joints, present_joints, step_series
from sessions.repository import get_session
from sessions.telemetry import read_telemetry

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

PAGES = 2
SETTINGS_LINES = 8
"""Lines of settings on page 1 (the technical report lists every parameter)."""
SIDE_WORDS = {"left": "left", "right": "right", "both": "both sides", "none": "not recorded"}
"""The patient's affected side as page 1 says it (the store's ``affected_side``)."""
PHASE_BINS = 100
"""Bins of the gait cycle (1 % each) for the measured mean ± SD."""
MAX_EVENT_ROWS = 8
EVENT_ROW_H = 0.018
"""A line of the safety table, a fraction of the page height."""
TREND_H = 0.13
"""The across-sessions plots' height, a fraction of the page height."""
FOOTER_TOP = 0.05
"""Nothing but the footer (sign-off, page number) below this height."""
"""Lines of the safety summary; the rest are counted in one more line."""
MAX_NOTES_CHARS = 1400
"""Notes longer than this are cut on the report (the full text is in the technical report)."""
A4 = (8.27, 11.69)
PAGE_W_PT, PAGE_H_PT = A4[0] * POINTS_PER_INCH, A4[1] * POINTS_PER_INCH
MARGIN = 0.06
"""Left and right margin, a fraction of the page width: no text runs past it."""
INTENDED_USE = (
    "Intended use: research prototype, not a certified medical device; for research under an "
    "approved protocol, with a trained operator beside the participant at all times."
)
"""Page 1's footer line (docs/safety-and-intended-use.md says the rest)."""
MIN_SPAN = {"e_rms_deg": 2.0, "effort_pct": 10.0}
"""The smallest y range of an across-sessions plot (° or %): a nearly constant series is a
flat line in a sensible range, not noise stretched over the whole axis."""
BLUE, ORANGE, GREY, RED = "#0b61d8", "#c2410c", "#6e7781", "#cf222e"
JOINT_COLORS = {"hip": "#0b61d8", "knee": "#1a7f37", "ankle": "#8250df"}
JOINT_WORDS = {"hip": "hip flexion", "knee": "knee flexion", "ankle": "ankle dorsiflexion"}


def when_words(value: datetime | None) -> str:
    """``17 Dec 2026, 10:32 UTC``."""
    return MISSING if value is None else value.strftime("%d %b %Y, %H:%M UTC")


def _arrow(change: float | None, better_when_lower: bool) -> str:
    """An arrow for a change and whether it is an improvement (a word: colour is not enough)."""
    if change is None or not np.isfinite(change) or abs(change) < 1e-9:
        return "="
    up = change > 0
    better = (not up) if better_when_lower else up
    return ("▲" if up else "▼") + (" better" if better else " worse")


# -- the data of the plots -------------------------------------------------------------------


def gait_cycle_bins(
    phase: NDArray[np.floating], values: NDArray[np.floating], bins: int = PHASE_BINS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centre (%), mean and SD of ``values`` in each 1 % bin of the gait cycle; NaN where a
    bin has no sample (the stance phase of a swing-only exoskeleton)."""
    phase = np.asarray(phase, float)
    values = np.asarray(values, float)
    ok = np.isfinite(phase) & np.isfinite(values)
    index = np.clip((phase[ok] * bins).astype(int), 0, bins - 1)
    v = values[ok]
    n = np.bincount(index, minlength=bins).astype(float)
    s = np.bincount(index, weights=v, minlength=bins)
    s2 = np.bincount(index, weights=v * v, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s / n
        std = np.sqrt(np.maximum(s2 / n - mean * mean, 0.0))
    centre = (np.arange(bins) + 0.5) * 100.0 / bins
    return centre, mean, std


def per_step_shares(
    series: dict[str, JointSeries], joints: Sequence[str], ceiling: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per step: start time (s), assistance (% of the ceiling) and the patient's effort (%),
    each the mean over the actuated joints."""
    mine = [series[j] for j in joints if j in series and len(series[j].step)]
    if not mine:
        empty = np.zeros(0)
        return empty, empty, empty
    t = mine[0].t_start_s
    assistance = np.nanmean(
        np.vstack([100.0 * s.robot_stiffness_nm_per_rad / ceiling for s in mine]), axis=0
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        effort = np.nanmean(
            np.vstack(
                [
                    100.0
                    * np.abs(s.tau_user_rms_nm)
                    / (np.abs(s.tau_user_rms_nm) + np.abs(s.tau_robot_rms_nm))
                    for s in mine
                ]
            ),
            axis=0,
        )
    return t, assistance, effort


def _smooth(values: NDArray[np.float64], width: int) -> NDArray[np.float64]:
    """Running mean over ``width`` steps, NaNs left out (a long session's per-step scatter
    would hide the trend)."""
    if width <= 1 or values.size == 0:
        return values
    ok = np.isfinite(values)
    kernel = np.ones(width)
    num = np.convolve(np.where(ok, values, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


# -- drawing ---------------------------------------------------------------------------------


def _page(title: str, subtitle: str) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=A4)
    fig.text(0.06, 0.965, title, fontsize=15, fontweight="bold", va="top")
    fig.text(
        0.06,
        0.94,
        fit(subtitle, (1.0 - 2 * MARGIN) * PAGE_W_PT, 9),
        fontsize=9,
        color=GREY,
        va="top",
    )
    return fig


BOX_H = 0.07
"""A figure box's height, a fraction of the page height (label, value, two lines of note)."""


def _box(
    fig: Figure, x: float, y: float, w: float, label: str, value: str, note: str, unit: str = ""
) -> None:
    """A figure in a box: every string measured to stay inside it (the note wraps to two
    lines, the value shortens before it reaches the unit)."""
    from matplotlib.patches import FancyBboxPatch

    fig.patches.append(
        FancyBboxPatch(
            (x, y),
            w,
            BOX_H,
            boxstyle="round,pad=0.004",
            transform=fig.transFigure,
            facecolor="#f6f8fa",
            edgecolor="#d0d7de",
            gid="frame",
        )
    )
    inner = (w - 0.014) * PAGE_W_PT
    fig.text(x + 0.008, y + 0.064, fit(label, inner, 7.5), fontsize=7.5, color=GREY, va="top")
    unit_w = text_width_pt(unit, 7.5) + 4.0 if unit else 0.0
    value = fit(value, inner - unit_w, 13, "bold")
    fig.text(x + 0.008, y + 0.040, value, fontsize=13, fontweight="bold", va="center")
    if unit:
        fig.text(x + w - 0.006, y + 0.040, unit, fontsize=7.5, va="center", ha="right")
    lines = wrap(note, inner, 6.5, max_lines=2)
    fig.text(
        x + 0.008, y + 0.026, "\n".join(lines), fontsize=6.5, color=GREY, va="top",
        linespacing=1.15,
    )  # fmt: skip


def _fitted_cells(
    rows: Sequence[Sequence[str]], widths: Sequence[float], width_frac: float
) -> list[list[str]]:
    """Cell texts shortened to their columns (matplotlib pads a cell by 10 % each side)."""
    room = [0.8 * w * width_frac * PAGE_W_PT for w in widths]
    return [[fit(str(c), room[i], 7.5) for i, c in enumerate(row)] for row in rows]


def _table(
    fig: Figure,
    rect: tuple[float, float, float, float],
    header: Sequence[str],
    rows: Sequence[Sequence[str]],
    widths: Sequence[float] | None = None,
) -> None:
    from matplotlib.transforms import Bbox

    ax = fig.add_axes(rect)
    ax.axis("off")
    if not rows:
        return
    if widths is None:
        widths = [1.0 / len(header)] * len(header)
    table = ax.table(
        cellText=_fitted_cells(rows, widths, rect[2]),
        colLabels=_fitted_cells([header], widths, rect[2])[0],
        colWidths=list(widths),
        loc="upper left",
        cellLoc="left",
        bbox=Bbox.from_bounds(0.0, 0.0, 1.0, 1.0),
    )
    table.auto_set_font_size(False)
    table.set_fontsize(7.5)
    for (row, _col), cell in table.get_celld().items():
        cell.set_edgecolor("#d0d7de")
        if row == 0:
            cell.set_facecolor("#eaeef2")
            cell.set_text_props(fontweight="bold")


def _gait_axes(
    ax: Axes,
    joint: str,
    phase: NDArray[np.floating] | None,
    q_deg: NDArray[np.floating] | None,
    steps: int,
) -> None:
    cycle = load_normative_cycle()
    i = JOINTS.index(joint)
    x = cycle.phase * 100.0
    mean, sd = cycle.angles_deg[:, i], cycle.angles_sd_deg[:, i]
    ax.fill_between(x, mean - sd, mean + sd, color="#d0d7de", label="normal (mean ± 1 SD)")
    ax.plot(x, mean, color=GREY, lw=1.0, ls="--")
    if phase is not None and q_deg is not None and steps:
        centre, m, s = gait_cycle_bins(phase, q_deg)
        color = JOINT_COLORS[joint]
        ax.fill_between(centre, m - s, m + s, color=color, alpha=0.25, lw=0)
        ax.plot(centre, m, color=color, lw=2.0, label=f"this session (mean ± SD, {steps} cycles)")
        recorded = np.isfinite(m)
        if recorded.any() and not recorded.all():
            first = float(centre[recorded][0])
            ax.axvspan(0, first - 0.5, color="#f6f8fa", zorder=0)
            ax.text(
                (first - 0.5) / 2,
                0.04,
                "stance: not assisted,\nnot recorded",
                transform=ax.get_xaxis_transform(),
                ha="center",
                fontsize=6,
                color=GREY,
            )
    ax.set_xlim(0, 100)
    ax.set_title(f"{joint.capitalize()}: {JOINT_WORDS[joint]} (°)", fontsize=8.5, loc="left")
    ax.set_xlabel("gait cycle (%), heel strike to heel strike", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


def _page_one(
    session: TherapySession,
    outcome: SessionOutcome,
    earlier: Sequence[SessionOutcome],
    phase: NDArray[np.floating] | None,
    q_deg: NDArray[np.floating] | None,
) -> Figure:
    fig = _page(
        "Gait training — session report",
        f"Patient {session.patient.code} · session {session.id} · {when_words(session.started_at)}",
    )
    therapist = session.therapist.username if session.therapist else MISSING
    state = session.state + (f" ({session.end_reason})" if session.end_reason else "")
    died = next((e for e in session.safety_events if e.kind == "loop_died"), None)
    if died is not None:  # its sentence (the end reason) is too long for the header: the
        state = f"{session.state} ({died.message})"  # cause here, the words in the event table
    unassisted = without_assistance(session, outcome.duration_s)
    if unassisted["ended_stopped"]:
        last = unassisted["spans"][-1]
        state = f"{session.state}, but ended stopped by safety: {last['sentence']}"
    header = [
        ("Patient", session.patient.code),
        ("Therapist", therapist),
        ("Date", when_words(session.started_at)),
        ("Duration", duration_words(outcome.duration_s)),
        ("Affected side", SIDE_WORDS.get(session.patient.affected_side, MISSING)),
        ("Earlier sessions", str(len(earlier))),
    ]
    key_w, col_w = 0.13, 0.43
    for n, (key, value) in enumerate(header):
        col, row = n % 2, n // 2
        x = MARGIN + col * (col_w + 0.02)
        y = 0.912 - row * 0.02
        fig.text(x, y, key, fontsize=8.5, color=GREY, va="top")
        room = (col_w - key_w - 0.01) * PAGE_W_PT
        fig.text(
            x + key_w, y, fit(value, room, 8.5, "bold"), fontsize=8.5, fontweight="bold", va="top"
        )
    room = (1.0 - 2 * MARGIN - key_w) * PAGE_W_PT  # the state on a line of its own, whole width
    fig.text(MARGIN, 0.852, "Session", fontsize=8.5, color=GREY, va="top")
    fig.text(
        MARGIN + key_w, 0.852, fit(f"{session.id}, {state}", room, 8.5, "bold"),
        fontsize=8.5, fontweight="bold", va="top",
    )  # fmt: skip

    fig.text(MARGIN, 0.826, "Settings", fontsize=10, fontweight="bold", va="top")
    lines: list[str] = []
    for line in settings_in_words(session):
        lines += wrap(line, (1.0 - 2 * MARGIN) * PAGE_W_PT, 7.8)
    fig.text(
        MARGIN, 0.806, "\n".join(lines[:SETTINGS_LINES]), fontsize=7.8, va="top", linespacing=1.4
    )

    previous = {
        name: np.nanmean([getattr(o, name) for o in earlier if getattr(o, name) is not None])
        if any(getattr(o, name) is not None for o in earlier)
        else None
        for name in ("steps", "cadence_steps_per_min", "distance_m", "effort_pct")
    }

    def before(name: str, unit: str) -> str:
        value = previous.get(name)
        return "first session" if value is None else f"earlier mean {format_number(value, 3, unit)}"

    boxes = [
        ("Steps (both legs)", str(outcome.steps), "", before("steps", "")),
        (
            "Cadence",
            format_number(outcome.cadence_steps_per_min, 3),
            "steps/min",
            before("cadence_steps_per_min", "/min"),
        ),
        ("Distance", format_number(outcome.distance_m, 3), "m", before("distance_m", "m")),
        ("Walking time", duration_words(outcome.walking_time_s), "", "first step to last"),
        ("Assistance", format_number(outcome.assistance_pct, 2), "%", "robot stiffness / maximum"),
        ("Patient effort", format_number(outcome.effort_pct, 2), "%", before("effort_pct", "%")),
    ]
    for n, (label, value, unit, note) in enumerate(boxes):
        _box(fig, 0.06 + n * 0.148, 0.595, 0.138, label, value, note, unit)

    fig.text(0.06, 0.585, "Per joint", fontsize=10, fontweight="bold", va="top")
    rows = []
    for joint, j in outcome.joints.items():
        earlier_e = [
            v for o in earlier if joint in o.joints and (v := o.joints[joint].e_rms_deg) is not None
        ]
        mean_before = float(np.mean(earlier_e)) if earlier_e else None
        change = None if mean_before is None or j.e_rms_deg is None else j.e_rms_deg - mean_before
        rows.append(
            [
                joint + ("" if j.actuated else " (free)"),
                format_number(j.e_rms_deg, 3, "°"),
                format_number(mean_before, 3, "°"),
                MISSING if change is None else f"{_arrow(change, True)} ({change:+.2g}°)",
                format_number(j.effort_pct, 2, "%"),
                format_number(j.robot_share_pct, 2, "%"),
                format_number(j.assistance_pct, 2, "%"),
            ]
        )
    _table(
        fig,
        (0.06, 0.585 - 0.026 * (len(rows) + 1) - 0.02, 0.88, 0.026 * (len(rows) + 1)),
        [
            "joint",
            "tracking error",
            "earlier sessions",
            "change",
            "patient effort",
            "robot share",
            "assistance",
        ],
        rows,
        widths=[0.12, 0.14, 0.15, 0.18, 0.14, 0.13, 0.14],
    )
    caption = wrap(
        "Tracking error: RMS distance from the normal pattern over the swing phase (lower is "
        "closer).\nPatient effort: the patient's share of the joint torque; robot share: the "
        "rest. Assistance: robot stiffness as a share of its maximum.",
        (1.0 - 2 * MARGIN) * PAGE_W_PT,
        6.8,
        max_lines=3,
    )
    fig.text(0.06, 0.445, "\n".join(caption), fontsize=6.8, color=GREY, va="top", linespacing=1.3)

    joints = list(present_joints(session.exoskeleton_configuration))
    fig.text(0.06, 0.415, "Gait cycle", fontsize=10, fontweight="bold", va="top")
    width = 0.88 / len(joints)
    for n, joint in enumerate(joints):
        ax = fig.add_axes((0.06 + n * width + 0.035, 0.09, width - 0.06, 0.29))
        i = JOINTS.index(joint)
        _gait_axes(
            ax,
            joint,
            phase,
            None if q_deg is None else q_deg[:, i],
            outcome.gait_cycles,
        )
        if n == 0:
            ax.legend(fontsize=6.2, loc="upper left", frameon=False)
    fig.text(
        0.06,
        0.035,
        f"Normal band: a healthy adult walking at {load_normative_cycle().speed_m_s:g} m/s "
        "(Falisse et al. 2019), mean ± 1 SD.",
        fontsize=6.8,
        color=GREY,
    )
    fig.text(0.94, 0.035, "page 1 of 2", fontsize=7, color=GREY, ha="right")
    fig.text(
        MARGIN, 0.008, "\n".join(wrap(INTENDED_USE, (1.0 - 2 * MARGIN) * PAGE_W_PT, 6.8, "bold")),
        fontsize=6.8, fontweight="bold", color=GREY, va="bottom", linespacing=1.25,
    )  # fmt: skip
    return fig


def _events_rows(groups: Sequence[EventGroup]) -> list[list[str]]:
    ordered = sorted(groups, key=lambda g: (not g.stops, -g.count))
    rows = [
        [
            g.words,
            g.joint or MISSING,
            str(g.count),
            f"{g.first_t_s:.0f}–{g.last_t_s:.0f} s" if g.count > 1 else f"{g.first_t_s:.0f} s",
            "yes" if g.stops else "no",
        ]
        for g in ordered[:MAX_EVENT_ROWS]
    ]
    rest = ordered[MAX_EVENT_ROWS:]
    if rest:
        rows.append(
            [
                f"{len(rest)} other kinds",
                MISSING,
                str(sum(g.count for g in rest)),
                MISSING,
                "see appendix",
            ]
        )
    return rows


def _page_two(
    session: TherapySession,
    outcome: SessionOutcome,
    earlier: Sequence[SessionOutcome],
    series: dict[str, JointSeries],
) -> Figure:
    fig = _page(
        "Over the session and across sessions",
        f"Patient {session.patient.code} · session {session.id} · {when_words(session.started_at)}",
    )
    from matplotlib.dates import date2num

    active = list(active_joints(session.exoskeleton_configuration))
    t, assistance, effort = per_step_shares(series, active, stiffness_ceiling(session))
    ax = fig.add_axes((0.12, 0.68, 0.79, 0.22))  # room for the % label and the last tick
    ax.set_title("Assistance and patient effort, step by step", fontsize=10, loc="left")
    if t.size:
        minutes = t / 60.0
        width = max(1, t.size // 60)
        ax.plot(minutes, assistance, ".", ms=1.5, color=BLUE, alpha=0.35)
        ax.plot(minutes, _smooth(assistance, width), color=BLUE, lw=2, label="assistance (%)")
        ax.plot(minutes, effort, ".", ms=1.5, color=ORANGE, alpha=0.35)
        ax.plot(minutes, _smooth(effort, width), color=ORANGE, lw=2, label="patient effort (%)")
        t0 = 0.0
        span_min = max(float(minutes[-1] - minutes[0]), 1e-9)
        labelled: list[float] = []
        for g in group_changes(session.parameter_changes):
            if g.first_t_s is None or g.parameter not in ("alpha", "beta", "kind"):
                continue
            x = (float(g.first_t_s) - t0) / 60.0
            ax.axvline(x, color=GREY, lw=0.8, ls=":")
            if any(abs(x - other) < 0.02 * span_min for other in labelled):
                continue  # a word per change, but never one over another (the line stays)
            labelled.append(x)
            word = {"alpha": "guidance", "beta": "effort", "kind": "controller"}[g.parameter]
            ax.text(
                x, 0.97, f" {word} ", transform=ax.get_xaxis_transform(), fontsize=6,
                rotation=90, va="top", ha="right", color=GREY,
            )  # fmt: skip
        stops = [e.t_s for e in session.safety_events if e.kind in ("estop", "rom_stop")]
        stops += [e.t_s for e in session.safety_events if e.kind == "velocity_limit"]
        if stops:
            ax.vlines(
                [(s - t0) / 60.0 for s in stops], 0, 1, transform=ax.get_xaxis_transform(),
                color=RED, lw=1.2, label="safety stop",
            )  # fmt: skip
        limits = [e.t_s for e in session.safety_events if e.kind not in ("estop", "rom_stop")]
        if limits:
            ax.vlines(
                [(s - t0) / 60.0 for s in limits], 0, 0.04, transform=ax.get_xaxis_transform(),
                color=RED, lw=0.5, alpha=0.5, label="limit reached (tick)",
            )  # fmt: skip
        ax.legend(  # below the axis: over the plot it covered the change words
            fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncols=4, frameon=False
        )
    else:
        ax.text(0.5, 0.5, "no steps recorded", ha="center", transform=ax.transAxes)
    ax.set_ylim(0, 105)
    ax.set_ylabel("%", fontsize=8)
    ax.set_xlabel("session time (min)", fontsize=7.5)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)

    y = 0.6  # the cursor down the page: each block starts where the one above ended
    fig.text(MARGIN, y, "Safety", fontsize=10, fontweight="bold", va="top")
    y -= 0.022
    groups = group_events(session.safety_events)
    rows = _events_rows(groups)
    unassisted = without_assistance(session, outcome.duration_s)
    if rows:
        stopped = sum(g.count for g in groups if g.stops)
        spans = unassisted["spans"]
        causes = (
            f"first from {duration_words(spans[0]['from_t_s'])}: {spans[0]['words']}"
            + (f", {len(spans) - 1} more" if len(spans) > 1 else "")
            if spans
            else ""
        )
        sentence = wrap(
            f"{sum(g.count for g in groups)} events, {stopped} of which stopped the robot. "
            f"Without assistance: {duration_words(unassisted['seconds'])} of "
            f"{duration_words(unassisted['of_seconds'])}" + (f" ({causes})." if spans else "."),
            (1.0 - 2 * MARGIN) * PAGE_W_PT,
            8,
            max_lines=3,
        )
        fig.text(MARGIN, y, "\n".join(sentence), fontsize=8, va="top", linespacing=1.3)
        y -= len(sentence) * 8 * 1.3 / PAGE_H_PT + 0.008
        height = EVENT_ROW_H * (len(rows) + 1)
        _table(
            fig,
            (MARGIN, y - height, 1.0 - 2 * MARGIN, height),
            ["what happened", "joint", "times", "when (session time)", "robot stopped"],
            rows,
            widths=[0.42, 0.1, 0.1, 0.22, 0.16],
        )
        y -= height
    else:
        fig.text(MARGIN, y, "No safety event.", fontsize=8, va="top")
        y -= 0.015

    top = y - 0.03
    fig.text(MARGIN, top, "Across sessions", fontsize=10, fontweight="bold", va="top")
    everything = [*earlier, outcome]
    dated = [o for o in everything if o.started_at is not None]
    for n, (metric, label) in enumerate(
        (("e_rms_deg", "tracking error (°)"), ("effort_pct", "patient effort (%)"))
    ):
        ax = fig.add_axes((0.1 + n * 0.46, top - 0.04 - TREND_H, 0.36, TREND_H))
        shown = False
        for joint in active if metric == "effort_pct" else list(outcome.joints):
            pts = [
                (date2num(o.started_at), getattr(o.joints[joint], metric))
                for o in dated
                if o.started_at is not None
                and joint in o.joints
                and getattr(o.joints[joint], metric) is not None
            ]
            if not pts:
                continue
            shown = True
            ax.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                "o-",
                ms=3,
                lw=1.2,
                color=JOINT_COLORS[joint],
                label=joint,
            )
            if dated and dated[-1] is outcome:
                ax.plot([pts[-1][0]], [pts[-1][1]], "o", ms=8, mfc="none", mec="black")
        ax.set_title(label, fontsize=8.5, loc="left")
        ax.tick_params(labelsize=6.5)
        ax.grid(alpha=0.3)
        if shown:
            ax.legend(fontsize=6, loc="best")
            date_axis(ax, [o.started_at for o in dated if o.started_at is not None])
            min_span(ax, MIN_SPAN[metric])
        else:
            ax.text(0.5, 0.5, "nothing measured", ha="center", transform=ax.transAxes)
    caption_y = top - 0.04 - TREND_H - 0.035
    fig.text(
        MARGIN,
        caption_y,
        "Circled: this session." + ("" if earlier else " First session: no trend yet."),
        fontsize=6.8,
        color=GREY,
    )

    notes_top = caption_y - 0.018
    fig.text(0.06, notes_top, "Notes", fontsize=10, fontweight="bold", va="top")
    notes = (session.notes or "").strip() or "No notes."
    if len(notes) > MAX_NOTES_CHARS:
        notes = notes[:MAX_NOTES_CHARS].rstrip() + " … (continued in the technical report)"
    line_h = 7.5 * 1.4 / PAGE_H_PT
    room = max(1, int((notes_top - 0.022 - FOOTER_TOP) / line_h))
    wrapped = wrap(notes, (1.0 - 2 * MARGIN) * PAGE_W_PT, 7.5, max_lines=room)
    fig.text(MARGIN, notes_top - 0.022, "\n".join(wrapped), fontsize=7.5, va="top", linespacing=1.4)
    if session.signed_off_at is not None:
        sign = f"Signed off by {session.signed_off_by} on {when_words(session.signed_off_at)}."
    else:
        sign = "Not signed off."
    fig.text(0.06, 0.03, sign, fontsize=8.5, fontweight="bold")
    fig.text(0.94, 0.03, "page 2 of 2", fontsize=7, color=GREY, ha="right")
    return fig


def date_ticks(dates: Sequence[datetime], most: int = 5) -> list[datetime]:
    """At most ``most`` days to label, each once: the sessions' own days (midnight), spread
    evenly, the first and the last kept. A date locator picks hours on a short span and
    labels each with its day ("23 Dec, 23 Dec, 24 Dec"); a day label belongs to one day."""
    days = sorted({d.replace(hour=0, minute=0, second=0, microsecond=0) for d in dates})
    if len(days) <= most:
        return days
    picks = np.linspace(0, len(days) - 1, most).round().astype(int)
    return [days[i] for i in sorted(set(picks.tolist()))]


def date_axis(ax: Axes, dates: Sequence[datetime]) -> None:
    """Dates on the x axis, one label per day (:func:`date_ticks`), a day either side when all
    sessions fall on one day (a single session must not stretch the axis over years)."""
    from datetime import timedelta

    from matplotlib.dates import date2num

    lo, hi = min(dates), max(dates)
    pad = max(timedelta(hours=12), (hi - lo) / 12)
    ticks = date_ticks(dates)
    lo, hi = min(lo - pad, ticks[0]), max(hi + pad, ticks[-1] + timedelta(days=1))
    ax.set_xlim(date2num(lo), date2num(hi))
    fmt = "%d %b %Y" if ticks[0].year != ticks[-1].year else "%d %b"
    ax.set_xticks([date2num(t + timedelta(hours=12)) for t in ticks])
    ax.set_xticklabels([t.strftime(fmt) for t in ticks])


def min_span(ax: Axes, span: float) -> None:
    """Widen the y axis to at least ``span`` around its data (a nearly constant series was
    stretched over 86.00–86.15 %: noise drawn as a trend)."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = (lo + hi) / 2.0
        ax.set_ylim(mid - span / 2.0, mid + span / 2.0)


def figures(db: Session, session_id: int) -> list[Figure]:
    """The two pages as matplotlib figures.

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    series = step_series(db, session_id)
    outcome = session_outcome(db, session, series)
    earlier = earlier_outcomes(db, session)
    table = read_telemetry(db, session_id)
    phase = q_deg = None
    if len(table):
        phase = table.column("phase")
        q_deg = model_rad_to_clinical_deg(table.joint("q_rad"))
    return [
        _page_one(session, outcome, earlier, phase, q_deg),
        _page_two(session, outcome, earlier, series),
    ]


def write_pdf(db: Session, session_id: int, out: str | Path | IO[bytes]) -> int:
    """Write the clinical report; returns its page count (always :data:`PAGES`).

    Raises:
        NotFoundError: no such session.
    """
    from matplotlib.backends.backend_pdf import PdfPages

    pages = figures(db, session_id)
    if isinstance(out, str | Path):
        Path(out).parent.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {"Title": f"exotutor session {session_id}", "Creator": "exotutor"}
    with PdfPages(out, metadata=info) as pdf:
        for fig in pages:
            pdf.savefig(fig)
    return len(pages)
