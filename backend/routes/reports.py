"""A session's files: the JSON and CSV reports, the telemetry (CSV and MCAP), the clinical and
technical PDFs (built once, :mod:`sessions.report_cache`), the FHIR export
(:mod:`sessions.fhir`), and the healthy reference the reports draw a patient against.

Handlers are plain ``def``: a report takes seconds, and the event loop streams telemetry.
Every file of a patient's session served is recorded in the audit log (who, what, when:
:class:`backend.audit.ReadLog`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path as FilePath
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.background import BackgroundTask

from backend.audit import Reads
from backend.deps import ReadDB, Scoped, Store, Therapist, VisibleSession
from backend.downloads import pdf_response, text_response
from backend.scope import Scope, session_site
from sessions.reports import iter_telemetry_csv, write_json, write_metrics_csv
from sessions.repository import get_session

router = APIRouter(prefix="/api", tags=["reports"])


@router.get("/sessions/{session_id}/report.json")
def report_json(
    session_id: VisibleSession, principal: Therapist, db: ReadDB, reads: Reads
) -> Response:
    out = text_response(
        write_json, db, session_id, "application/json", f"session-{session_id}.json"
    )
    reads.read(principal.username, "report.json", session_id)
    return out


@router.get("/sessions/{session_id}/report.csv")
def report_csv(
    session_id: VisibleSession, principal: Therapist, db: ReadDB, reads: Reads
) -> Response:
    out = text_response(
        write_metrics_csv, db, session_id, "text/csv", f"session-{session_id}-metrics.csv"
    )
    reads.read(principal.username, "report.csv", session_id)
    return out


@router.get("/sessions/{session_id}/telemetry.csv")
def telemetry_csv(
    session_id: VisibleSession, principal: Therapist, database: Store, reads: Reads
) -> StreamingResponse:
    """Every recorded frame, streamed chunk by chunk (constant memory for any length)."""
    with database.session() as db:
        get_session(db, session_id)  # 404 before anything is sent
    reads.read(principal.username, "telemetry.csv", session_id)

    def pieces() -> Iterator[str]:
        with database.session() as db:
            yield from iter_telemetry_csv(db, session_id)

    return StreamingResponse(
        pieces(),
        media_type="text/csv",
        headers={
            "Content-Disposition": f'attachment; filename="session-{session_id}-telemetry.csv"'
        },
    )


@router.get(
    "/sessions/{session_id}/telemetry.mcap",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def telemetry_mcap(
    session_id: VisibleSession, principal: Therapist, db: ReadDB, reads: Reads
) -> FileResponse:
    """The session's telemetry, step metrics and safety events as MCAP (Foxglove, Rerun,
    PlotJuggler): one JSON channel per signal group, stamped with the loop clock. Built in a
    temporary file (a long session is never held in memory) and streamed from it."""
    from sessions.mcap_export import write_mcap

    get_session(db, session_id)
    with tempfile.NamedTemporaryFile(suffix=".mcap", delete=False) as tmp:
        try:
            write_mcap(db, session_id, tmp)
        except BaseException:
            FilePath(tmp.name).unlink(missing_ok=True)
            raise
    reads.read(principal.username, "telemetry.mcap", session_id)
    return FileResponse(
        tmp.name,
        media_type="application/octet-stream",
        filename=f"session-{session_id}.mcap",
        background=BackgroundTask(FilePath(tmp.name).unlink, missing_ok=True),
    )


@router.get("/sessions/{session_id}/report.pdf")
def report_pdf(
    session_id: VisibleSession, principal: Therapist, scope: Scoped, database: Store, reads: Reads
) -> Response:
    """The two-page clinical report, built once and then served from the store
    (:mod:`sessions.report_cache`); ``report-technical.pdf`` has every detail. Both carry the
    therapist's notes: a researcher needs a therapist membership of the site (403)."""
    _require_free_text(database, scope, session_id)
    out = pdf_response(database, session_id, "clinical", f"session-{session_id}.pdf")
    reads.read(principal.username, "report.pdf", session_id)
    return out


@router.get("/sessions/{session_id}/report-technical.pdf")
def report_technical_pdf(
    session_id: VisibleSession, principal: Therapist, scope: Scoped, database: Store, reads: Reads
) -> Response:
    """The technical appendix: every page of the raw data, every change and event (grouped)."""
    _require_free_text(database, scope, session_id)
    out = pdf_response(database, session_id, "technical", f"session-{session_id}-technical.pdf")
    reads.read(principal.username, "report-technical.pdf", session_id)
    return out


@router.get("/sessions/{session_id}/fhir")
def fhir_bundle(
    session_id: VisibleSession, principal: Therapist, scope: Scoped, db: ReadDB, reads: Reads
) -> JSONResponse:
    """The session as a FHIR R4 Bundle: a pseudonymous Patient, the Procedure, and an
    Observation per figure (UCUM units; LOINC codes where LOINC has one). The Procedure's
    ``note`` (the therapist's notes) is left out for a researcher who is not a therapist
    member of the site."""
    from sessions.fhir import bundle

    content = bundle(db, session_id)
    site = session_site(db, session_id)
    if site is not None and not scope.sees_notes(site):
        for entry in content.get("entry", []):
            entry.get("resource", {}).pop("note", None)
    reads.read(principal.username, "fhir", session_id)
    return JSONResponse(
        content,
        media_type="application/fhir+json",
        headers={"Content-Disposition": f'attachment; filename="session-{session_id}.fhir.json"'},
    )


def _require_free_text(database: Store, scope: Scope, session_id: int) -> None:
    """403 unless the caller may read the session's notes (:meth:`Scope.require_notes`)."""
    with database.session() as db:
        site = session_site(db, session_id)
    if site is not None:
        scope.require_notes(site)


@router.get("/reference/normal")
def normal_reference(_: Therapist) -> dict[str, Any]:
    """A healthy person's stride-to-stride variability, as the band drawn under a patient's
    tracking error: per joint, the RMS over the swing phase of the packaged reference
    subject's standard deviation (Falisse et al. 2019; docs/science.md). A tracking error in
    the band is as close to the pattern as a healthy walker keeps to their own mean."""
    import numpy as np

    from controller.model.conventions import JOINTS
    from controller.model.gait import load_normative_cycle, toe_off_phase

    cycle = load_normative_cycle()
    swing = cycle.phase >= toe_off_phase(cycle)
    sd = cycle.angles_sd_deg[swing]
    return {
        "source": f"{cycle.dataset}: mean ± 1 SD of a healthy adult at {cycle.speed_m_s:g} m/s",
        "toe_off_pct": 100.0 * float(toe_off_phase(cycle)),
        "joints": {
            j: {"e_rms_deg": float(np.sqrt(np.mean(sd[:, i] ** 2)))} for i, j in enumerate(JOINTS)
        },
    }
