"""The clinical report: two pages for any session, its plots drawn, its figures those of
:mod:`sessions.outcomes`; the technical report groups what the clinical one summarises; both
are built once and then served from the store until what they show changes."""

from __future__ import annotations

import io
import shutil
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pypdf
import pypdfium2
import pytest
from sqlalchemy import select

from controller.runtime.telemetry import PACKED_COLUMNS
from sessions import clinical_report, report_cache, reports
from sessions.db import Database, open_database
from sessions.models import StepMetric
from sessions.outcomes import group_changes, group_events, session_outcome
from sessions.repository import (
    add_safety_event,
    add_step_metrics,
    change_parameter,
    create_user,
    get_session,
    transition,
)
from sessions.stepmetrics import METRIC_FIELDS
from sessions.telemetry import append_rows, read_telemetry

from .conftest import record_run

LONG_STEPS = 1000
_T = PACKED_COLUMNS.index("t_s")
_STEP = PACKED_COLUMNS.index("step")


@pytest.fixture
def sqlite_db(sqlite_template: Path, tmp_path: Path) -> Iterator[Database]:
    """SQLite only: the 1000-step session is 14 MB of telemetry; the PostgreSQL path of the
    store is covered by the other report tests."""
    path = tmp_path / "exotutor.sqlite3"
    shutil.copyfile(sqlite_template, path)
    db = open_database(f"sqlite:///{path}")
    yield db
    db.close()


def long_session(database: Database, sim_runs, steps: int = LONG_STEPS) -> int:
    """A completed session of ``steps`` steps: a simulated run's steps repeated (telemetry
    and per-step metrics), with what a long session accumulates: a limit brushed at every
    step, slider drags that end where they began, no-op changes, an e-stop, notes."""
    earlier = record_run(database, sim_runs[10.0], started_at=datetime.now(UTC) - timedelta(days=6))
    template = record_run(database, sim_runs[40.0], state="running")
    with database.transaction() as db:
        rows = read_telemetry(db, template).rows
        metrics = [
            {f: getattr(m, f) for f in ("step", "subphase", "joint", *METRIC_FIELDS)}
            for m in db.scalars(select(StepMetric).where(StepMetric.session_id == template))
        ]
        db.execute(StepMetric.__table__.delete().where(StepMetric.session_id == template))
        from sessions.models import TelemetryChunk

        db.execute(TelemetryChunk.__table__.delete().where(TelemetryChunk.session_id == template))
        n = int(rows[:, _STEP].max()) + 1
        stride = float(
            np.median(np.diff(sorted({m["t_start_s"] for m in metrics if m["subphase"] == 1})))
        )
        for block in range(steps // n):
            tiled = rows.copy()
            tiled[:, _STEP] += block * n
            tiled[:, _T] += block * n * stride
            append_rows(db, template, tiled)
            add_step_metrics(
                db,
                template,
                [
                    {
                        **m,
                        "step": m["step"] + block * n,
                        "t_start_s": m["t_start_s"] + block * n * stride,
                    }
                    for m in metrics
                ],
            )
        session = get_session(db, template)
        session.recorded_frames = (steps // n) * rows.shape[0]
        session.scenario = {"speed_kmh": 1.9, "duration_s": 1800.0}
        user = create_user(db, "tess", "therapist", "long enough")
        session.therapist_id = user.id
        for i in range(steps):
            add_safety_event(
                db, template, "rom_warning", 1.0 + i * stride, joint="knee", value=60.4, limit=60.0
            )
        add_safety_event(db, template, "estop", 50.0, message="e-stop: zero torque, latched")
        for i in range(40):  # a slider dragged and back, then a real change; β set to itself
            change_parameter(
                db,
                template,
                "stiffness_nm_per_rad",
                40.0 + (i if i < 20 else 39 - i),
                user=user,
                t_s=10.0 + 0.1 * i,
            )
            change_parameter(
                db, template, "damping_nms_per_rad", 2.0, user=user, t_s=10.0 + 0.1 * i
            )
        change_parameter(
            db, template, "stiffness_nm_per_rad", 55.0, user=user, reason="more help", t_s=120.0
        )
        session.notes = "Walked 30 min without a break. Knee flexion better in late swing."
        transition(db, template, "completed")
    del earlier
    return template


def _colour_pixels(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 30) -> int:
    target = np.array(rgb)
    return int(np.sum(np.abs(image[..., :3].astype(int) - target).sum(axis=-1) < tolerance))


def test_a_1000_step_session_fits_two_pages_with_its_plots(
    sqlite_db: Database, sim_runs, tmp_path: Path
) -> None:
    sid = long_session(sqlite_db, sim_runs)
    path = tmp_path / "report.pdf"
    with sqlite_db.session() as db:
        pages = clinical_report.write_pdf(db, sid, path)
        outcome = session_outcome(db, get_session(db, sid))
    assert pages == 2 and len(pypdf.PdfReader(path).pages) == 2
    assert outcome.gait_cycles == LONG_STEPS and outcome.steps == 2 * LONG_STEPS
    one, two = (p.extract_text() for p in pypdf.PdfReader(path).pages)
    for words in (
        "P-001",
        "tess",
        "Steps (both legs)",
        "2000",
        "Cadence",
        "Distance",
        "Gait cycle",
    ):
        assert words in one, words
    assert f"{outcome.distance_m:.3g}" in one  # the treadmill distance, m
    assert "emergency stop" in two and str(LONG_STEPS) in two  # the limit, counted once
    assert "Walked 30 min without a break." in two and "Not signed off." in two
    assert "SPEC" not in one + two and "Plant:" not in one + two
    pdf = pypdfium2.PdfDocument(path)
    try:
        image = np.asarray(pdf[0].render(scale=2.0).to_pil().convert("RGB"))
    finally:
        pdf.close()
    # the normal band (light grey) and the knee's measured curve (green) are drawn
    assert _colour_pixels(image, (208, 215, 222), 8) > 12000
    assert _colour_pixels(image, (26, 127, 55), 40) > 800


def test_the_technical_report_groups_changes_and_events(sqlite_db: Database, sim_runs) -> None:
    sid = long_session(sqlite_db, sim_runs, steps=48)
    with sqlite_db.session() as db:
        session = get_session(db, sid)
        changes = group_changes(session.parameter_changes)
        events = group_events(session.safety_events)
        out = io.BytesIO()
        pages = reports.write_technical_pdf(db, sid, out)
    # the drag that came back to 40 and the damping set to itself are gone; the real change stays
    assert [(c.parameter, c.old_value, c.new_value) for c in changes] == [
        ("stiffness_nm_per_rad", 40.0, 55.0)
    ]
    assert {(e.kind, e.count) for e in events} == {("rom_warning", 48), ("estop", 1)}
    text = "".join(p.extract_text() for p in pypdf.PdfReader(out).pages)
    assert "more help" in text and "rom_warning" in text and pages <= 9
    assert "T0" not in text and "+00:00" not in text  # times without ISO clutter


def test_reports_are_built_once_and_rebuilt_when_the_notes_change(
    sqlite_db: Database, sim_runs
) -> None:
    sid = long_session(sqlite_db, sim_runs, steps=16)
    first = report_cache.report_pdf(sqlite_db, sid, "clinical")
    again = report_cache.report_pdf(sqlite_db, sid, "clinical")
    assert not first.cached and again.cached and again.data == first.data and first.pages == 2
    technical = report_cache.report_pdf(sqlite_db, sid, "technical")
    assert not technical.cached and technical.pages > 2
    with sqlite_db.transaction() as db:
        session = get_session(db, sid)
        session.signed_off_by, session.signed_off_at = "tess", datetime.now(UTC)
    signed = report_cache.report_pdf(sqlite_db, sid, "clinical")
    assert not signed.cached and b"Signed off by tess" not in first.data
    assert "Signed off by tess" in "".join(
        p.extract_text() for p in pypdf.PdfReader(io.BytesIO(signed.data)).pages
    )
    assert report_cache.report_pdf(sqlite_db, sid, "clinical").cached


@pytest.mark.parametrize("end_t_s", [60.0, 120.0])
def test_time_without_assistance_runs_from_each_stop_to_its_resume(end_t_s: float) -> None:
    from sessions.models import SafetyEvent
    from sessions.outcomes import unassisted_spans

    def ev(i: int, kind: str, t_s: float, joint: str | None = None) -> SafetyEvent:
        return SafetyEvent(id=i, kind=kind, t_s=t_s, joint=joint, message=kind)

    events = [
        ev(1, "rom_warning", 5.0, "knee"),  # a notice: help goes on
        ev(2, "rom_stop", 10.0, "knee"),
        ev(3, "reset", 20.0),  # re-armed, still paused: no help yet
        ev(4, "resumed", 25.0),
        ev(5, "paused", 40.0),
        ev(6, "resumed", 45.0),
        ev(7, "estop", 50.0),  # never resumed: to the end
    ]
    spans = unassisted_spans(events, end_t_s)
    assert [(s.from_t_s, s.to_t_s, s.cause) for s in spans] == [
        (10.0, 25.0, "rom_stop"),
        (40.0, 45.0, "paused"),
        (50.0, end_t_s, "estop"),
    ]
    assert sum(s.seconds for s in spans) == pytest.approx(15 + 5 + end_t_s - 50)
    assert spans[0].joint == "knee"
