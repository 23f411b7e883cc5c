"""The clinical report's layout, read back from the PDF itself: every text line's box (from
the PDF's text positions, pypdfium2) lies inside the page margins and inside the frame it
belongs to (a figure box, a table cell), no two lines overlap, and the date axis labels each
day once, for long names, a long end reason, many kinds of safety events and long notes,
with one session and with several."""

from __future__ import annotations

import io
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import numpy as np
import pypdfium2
import pytest

from sessions import clinical_report
from sessions.db import Database
from sessions.repository import (
    add_safety_event,
    change_parameter,
    create_patient,
    create_user,
    get_session,
    transition,
)

from .conftest import record_run

LONG_CODE = "P-" + "W" * 30  # the store's longest code, in the widest letter
LONG_USER = "m" * 64
LONG_REASON = (
    "completed (planned duration of 25 s reached) after the therapist pressed Stop twice while "
    "the dashboard link was being restored"
)
EVENT_KINDS = (
    "rom_warning", "rom_fade", "rom_stop", "stiffness_limit", "torque_limit",
    "torque_rate_limit", "velocity_limit", "stale_measurement", "non_finite", "estop",
    "link_loss",
)  # fmt: skip
TOLERANCE_PT = 0.6
"""Glyph boxes of neighbouring lines may touch (a descender's box); more is an overlap."""

Box = tuple[float, float, float, float]  # left, bottom, right, top in PDF points


def _session(database: Database, sim_runs, earlier: int) -> int:
    """A session with everything long, after ``earlier`` sessions of the same patient."""
    with database.transaction() as db:
        create_patient(db, LONG_CODE, birth_year=1950, affected_side="left")
    t0 = datetime(2026, 12, 23, 9, 0, tzinfo=UTC)
    for n in range(earlier):  # two a day, so a short span of days (the repeated-tick case)
        record_run(
            database,
            sim_runs[(10.0, 40.0, 120.0)[n % 3]],
            patient_code=LONG_CODE,
            started_at=t0 - timedelta(hours=6 * (earlier - n)),
        )
    sid = record_run(database, sim_runs[40.0], patient_code=LONG_CODE, state="running")
    with database.transaction() as db:
        session = get_session(db, sid)
        session.started_at = t0
        user = create_user(db, LONG_USER, "therapist", "long enough")
        session.therapist_id = user.id
        session.controller_kind, session.controller_params = "mpc", {"alpha": 1.0, "beta": 0.01}
        for i, kind in enumerate(EVENT_KINDS):
            for joint in ("hip", "knee", "ankle"):
                add_safety_event(
                    db, sid, kind, 1.0 + i, joint=joint, value=61.0, limit=60.0,
                    message=f"{kind} " + "with a very long message " * 6,
                )  # fmt: skip
        for i in range(30):  # guidance moved often, a few seconds apart
            change_parameter(db, sid, "alpha", 1.0 + i, user=user, t_s=2.0 + 0.5 * i)
        session.notes = ("Long note without breaks " + "W" * 150 + " ") * 12
        transition(db, sid, "completed", reason=LONG_REASON)
    return sid


def _text_lines(pdf: bytes) -> Iterator[tuple[int, Box, str, float, float]]:
    """Every text rectangle of every page: (page, box, text, page width, page height)."""
    doc = pypdfium2.PdfDocument(pdf)
    for n in range(len(doc)):
        page = doc[n]
        width, height = page.get_size()
        text = page.get_textpage()
        for i in range(text.count_rects()):
            box = text.get_rect(i)
            words = text.get_text_bounded(*box).strip()
            if words:
                yield n, box, words, width, height


def _frames(figures) -> dict[int, list[Box]]:
    """The figure boxes and table cells of each page, in PDF points."""
    out: dict[int, list[Box]] = {}
    for n, fig in enumerate(figures):
        fig.canvas.draw()  # lays the tables out
        renderer = fig.canvas.get_renderer()
        scale = 72.0 / fig.dpi
        boxes: list[Box] = []
        for patch in fig.patches:
            if patch.get_gid() == "frame":
                b = patch.get_window_extent(renderer)
                boxes.append((b.x0 * scale, b.y0 * scale, b.x1 * scale, b.y1 * scale))
        for ax in fig.axes:
            for table in ax.tables:
                for cell in table.get_celld().values():
                    b = cell.get_window_extent(renderer)
                    boxes.append((b.x0 * scale, b.y0 * scale, b.x1 * scale, b.y1 * scale))
        out[n] = boxes
    return out


def _overlap(a: Box, b: Box) -> float:
    return min(min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1]))


@pytest.mark.parametrize("earlier", [0, 7])
def test_no_text_leaves_its_frame_or_overlaps_another(
    database: Database, sim_runs, earlier: int
) -> None:
    sid = _session(database, sim_runs, earlier)
    with database.session() as db:
        figures = clinical_report.figures(db, sid)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.backends.backend_pdf import PdfPages

    buf = io.BytesIO()
    with PdfPages(buf) as pdf:
        for fig in figures:
            pdf.savefig(fig)
    for fig in figures:
        FigureCanvasAgg(fig)
    frames = _frames(figures)
    lines = list(_text_lines(buf.getvalue()))
    assert {n for n, *_ in lines} == {0, 1}

    problems: list[str] = []
    by_page: dict[int, list[tuple[Box, str]]] = {}
    for n, box, text, width, height in lines:
        margin = clinical_report.MARGIN * width - TOLERANCE_PT
        if box[0] < margin or box[2] > width - margin or box[1] < 0 or box[3] > height:
            problems.append(f"page {n + 1}: {text!r} past the margin at {box}")
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        for f in frames[n]:
            if (
                f[0] <= cx <= f[2]
                and f[1] <= cy <= f[3]
                and (
                    box[0] < f[0] - TOLERANCE_PT
                    or box[2] > f[2] + TOLERANCE_PT
                    or box[1] < f[1] - TOLERANCE_PT
                    or box[3] > f[3] + TOLERANCE_PT
                )
            ):
                problems.append(f"page {n + 1}: {text!r} out of its frame {f}")
        by_page.setdefault(n, []).append((box, text))
    for n, items in by_page.items():
        for i, (a, ta) in enumerate(items):
            for b, tb in items[i + 1 :]:
                if _overlap(a, b) > TOLERANCE_PT:
                    problems.append(f"page {n + 1}: {ta!r} overlaps {tb!r}")
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems[:40])
    words = " ".join(text for _n, _b, text, _w, _h in lines).replace(" ", "")
    assert "Affectedside" in words and "Intendeduse" in words


def test_each_day_is_labelled_once_and_a_flat_series_keeps_a_sensible_range() -> None:
    from matplotlib.dates import date2num
    from matplotlib.figure import Figure

    t0 = datetime(2026, 12, 23, 8, 0, tzinfo=UTC)
    dates = [t0, t0 + timedelta(hours=5), t0 + timedelta(hours=26)]
    fig = Figure()
    ax = fig.add_subplot()
    ax.plot([date2num(d) for d in dates], [86.00, 86.15, 86.07])
    clinical_report.date_axis(ax, dates)
    clinical_report.min_span(ax, clinical_report.MIN_SPAN["effort_pct"])
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["23 Dec", "24 Dec"]
    lo, hi = ax.get_ylim()
    assert hi - lo >= 10.0 and lo < 86.0 < 86.15 < hi
    many = [t0 + timedelta(days=d) for d in range(40)]
    assert len(set(clinical_report.date_ticks(many))) == len(clinical_report.date_ticks(many)) <= 5
    assert np.isfinite(lo)
