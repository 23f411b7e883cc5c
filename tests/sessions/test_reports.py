"""Reports: the PDF opens and shows the plots, CSV and JSON carry the stored numbers, and
exports are pseudonymous unless asked otherwise."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pypdf
import pypdfium2
import pypdfium2.raw as pdfium_c
import pytest

from controller.model.conventions import model_rad_to_clinical_deg
from controller.runtime.telemetry import PACKED_COLUMNS
from sessions import reports
from sessions.clinical_units import clinical_column_names
from sessions.db import Database
from sessions.errors import NotFoundError
from sessions.progress import session_summary
from sessions.repository import (
    add_safety_event,
    change_parameter,
    create_user,
    get_session,
    step_metrics,
    transition,
)
from sessions.telemetry import read_telemetry

from .conftest import record_run

PAGE_TITLES = [
    "summary",
    "joint angles vs reference",
    "user and robot torque",
    "robot stiffness over time",
    "patient stiffness per sub-phase",
    "parameter changes",
    "safety events",
    "progress across sessions",
]


@pytest.fixture
def session_id(database: Database, sim_runs) -> int:
    """A patient with two sessions; the second has parameter changes and safety events."""
    record_run(database, sim_runs[10.0])
    sid = record_run(database, sim_runs[40.0], state="running")
    with database.transaction() as db:
        user = create_user(db, "anna", "therapist", "long enough")
        get_session(db, sid).therapist_id = user.id
        change_parameter(
            db, sid, "stiffness_nm_per_rad", 55.0, user=user, reason="more help", t_s=4.0
        )
        add_safety_event(db, sid, "torque_limit", 6.5, joint="knee", value=62.0, limit=60.0)
        add_safety_event(db, sid, "velocity_limit", 7.25, joint="knee", value=9.1, limit=8.0)
        transition(db, sid, "completed")
    return sid


def _blue_pixels(image: np.ndarray) -> int:
    """Pixels of matplotlib's default blue (the measured angles)."""
    target = np.array([31, 119, 180])
    return int(np.sum(np.abs(image[..., :3].astype(int) - target).sum(axis=-1) < 40))


def test_technical_pdf_opens_with_every_plot(
    database: Database, session_id: int, tmp_path: Path
) -> None:
    path = tmp_path / "report.pdf"
    with database.session() as db:
        pages = reports.write_pdf(db, session_id, path, technical=True)
        assert reports.write_pdf(db, session_id, tmp_path / "clinical.pdf") == 2
    reader = pypdf.PdfReader(path)
    assert len(reader.pages) == pages == len(PAGE_TITLES)
    for page, title in zip(reader.pages, PAGE_TITLES, strict=True):
        assert title in page.extract_text()
    text = "".join(p.extract_text() for p in reader.pages)
    assert "P-001" in text and "more help" in text and "velocity_limit" in text
    assert "anna" not in text and "MCA" not in text and "1961" not in text  # pseudonymous
    pdf = pypdfium2.PdfDocument(path)
    try:
        paths = [
            sum(1 for o in pdf[i].get_objects() if o.type == pdfium_c.FPDF_PAGEOBJ_PATH)
            for i in range(len(pdf))
        ]
        picture = pdf[1].render(scale=1.0).to_pil()  # the angles page, 596 x 842 px
    finally:
        pdf.close()
    assert min(paths[1:5]) > 50, paths  # the plot pages are drawn figures, not empty frames
    picture.save(tmp_path / "angles.png")
    image = np.asarray(picture.convert("RGB"))
    assert image.shape[0] > 800 and _blue_pixels(image) > 1000  # three mean curves, ~2000 px


def test_identifiable_pdf_names_the_people(database: Database, session_id: int) -> None:
    with database.session() as db:
        first = reports.figures(db, session_id, identifiable=True)[0]
    page = io.BytesIO()
    first.savefig(page, format="pdf")  # the summary page alone, as the PDF draws it
    text = pypdf.PdfReader(page).pages[0].extract_text()
    assert "1961" in text and "MCA" in text and "IDENTIFIABLE" in text


def test_json_summary(database: Database, session_id: int) -> None:
    with database.session() as db:
        out = io.StringIO()
        reports.write_json(db, session_id, out)
        info = json.loads(out.getvalue())
        means = session_summary(db, session_id)
        full = reports.summary(db, session_id, identifiable=True)
    assert info["pseudonymous"] is True and info["patient"] == {"code": "P-001"}
    assert info["therapist"] is None and info["parameter_changes"][0]["user"] is None
    assert full["patient"]["birth_year"] == 1961 and full["therapist"] == "anna"
    assert info["session"]["state"] == "completed" and info["session"]["active_joints"] == ["knee"]
    assert info["metrics"]["knee"]["e_rms_deg"] == means.joints["knee"].e_rms_deg
    (change,) = info["parameter_changes"]
    assert (change["parameter"], change["old_value"], change["new_value"]) == (
        "stiffness_nm_per_rad",
        40.0,
        55.0,
    )
    assert [e["kind"] for e in info["safety_events"]] == ["torque_limit", "velocity_limit"]
    assert len(info["progress"]["sessions"]) == 2
    assert info["progress"]["last_vs_previous"]["last_session_id"] == session_id


def test_csv_of_metrics_and_of_raw_telemetry(database: Database, session_id: int, sim_runs) -> None:
    with database.session() as db:
        metrics, telemetry = io.StringIO(), io.StringIO()
        n_metrics = reports.write_metrics_csv(db, session_id, metrics)
        n_frames = reports.write_telemetry_csv(db, session_id, telemetry)
        stored = step_metrics(db, session_id)
        frames = read_telemetry(db, session_id)
    rows = list(csv.DictReader(io.StringIO(metrics.getvalue())))
    result = sim_runs[40.0]
    assert (
        n_metrics == len(rows) == len(stored) == result.steps * 2 * 3
    )  # steps × sub-phases × joints
    assert [float(r["e_rms_deg"]) for r in rows] == [m.e_rms_deg for m in stored]
    table = list(csv.reader(io.StringIO(telemetry.getvalue())))
    width = len(PACKED_COLUMNS)  # the stored columns first, as before, then the clinical block
    assert tuple(table[0][:width]) == PACKED_COLUMNS
    assert table[0][width:] == clinical_column_names(("hip", "knee", "ankle"))
    assert n_frames == len(table) - 1 == result.q_rad.size // 3
    body = np.array([r[:width] for r in table[1:]], dtype=float)
    np.testing.assert_allclose(body, frames.rows, rtol=1e-6, equal_nan=True)
    named = list(csv.DictReader(io.StringIO(telemetry.getvalue())))
    assert all(r["step"].isdigit() and r["tick"].isdigit() and r["t_ns"].isdigit() for r in named)
    knee = model_rad_to_clinical_deg(frames.joint("q_rad").astype(np.float64))[:, 1]
    np.testing.assert_allclose([float(r["knee_deg"]) for r in named], knee, rtol=1e-6)
    tau = [float(r["knee_tau_robot_nm"]) for r in named]  # clinical sign: the knee's flips
    np.testing.assert_allclose(tau, -frames.joint("tau_robot_nm")[:, 1], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        [float(r["phase_pct"]) for r in named], 100.0 * frames.column("phase"), rtol=1e-6
    )


def test_a_missing_session_is_a_clear_error(database: Database) -> None:
    with database.session() as db, pytest.raises(NotFoundError, match="session 42 does not exist"):
        reports.summary(db, 42)
