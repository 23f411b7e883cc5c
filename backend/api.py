"""The REST API under ``/api`` (OpenAPI at ``/docs``): thin handlers over the manager and store.

Handlers are plain ``def`` (FastAPI runs them in its thread pool): starting a session spawns
a process and report rendering takes seconds, and neither may hold up the event loop that
streams telemetry.
"""

from __future__ import annotations

import asyncio
import io
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path as FilePath
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends, Path, Query, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.background import BackgroundTask

from backend.jobs import JOBS, JobOut, ReplayIn
from backend.manager import LATCH_REPLY_WAIT_S, ConflictError, SessionManager
from backend.schemas import (
    CLINICAL_ALPHA_RANGE,
    CLINICAL_BETA_RANGE,
    DURATION_RANGE_S,
    ControllerOut,
    EStopOut,
    Me,
    PatientIn,
    PatientOut,
    PatientPatch,
    SafetyResetIn,
    SafetyResetOut,
    SessionIn,
    SessionOut,
    UserIn,
    UserOut,
    ViewerOut,
    WeightsIn,
    WeightsOut,
)
from backend.security import Admin, CurrentUser, Researcher, SignedUser, Therapist
from backend.viewer_proxy import COOKIE, COOKIE_TTL_S, viewer_cookie
from controller.control.base import CONTROLLER_KINDS
from controller.model.exoskeleton import CONFIGURATIONS, RANGE_OF_MOTION_DEG
from controller.model.gait import SPEED_RANGE_KMH
from controller.sim.patient import DEFAULT_PRESET, PRESETS
from controller.sim.scenario import exoskeleton_of
from controller.validation import check_controller_acts, controller_joints
from sessions.db import Database
from sessions.errors import NotFoundError
from sessions.models import Patient, TherapySession, User
from sessions.progress import patient_progress
from sessions.report_cache import report_pdf as cached_report
from sessions.reports import iter_telemetry_csv, write_json, write_metrics_csv
from sessions.repository import create_patient, create_user, effective_parameters, get_session

router = APIRouter(prefix="/api")


def _database(request: Request) -> Database:
    return request.app.state.database


# ``async``: FastAPI runs a plain ``def`` dependency on its worker threads, and the e-stop,
# which uses the manager, must never wait for one (a login flood fills them).
async def _manager(request: Request) -> SessionManager:
    return request.app.state.manager


def _db(database: Annotated[Database, Depends(_database)]) -> Iterator[Session]:
    with database.transaction() as db:
        yield db


# "function": commit before the response leaves, so a client never reads ahead of its write.
def _read_db(database: Annotated[Database, Depends(_database)]) -> Iterator[Session]:
    with database.session() as db:
        yield db


DB = Annotated[Session, Depends(_db, scope="function")]
ReadDB = Annotated[Session, Depends(_read_db, scope="function")]
"""Reads (lists, reports) do not take SQLite's write lock: the recorder keeps writing."""
SessionId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A session's id")]
PatientId = Annotated[int, Path(ge=1, le=2**31 - 1, description="A patient's id")]
Manager = Annotated[SessionManager, Depends(_manager)]


# -- health and auth ------------------------------------------------------------------------


@router.get("/health", tags=["server"])
async def health(request: Request) -> dict[str, Any]:
    """Whether the server is up (no token needed): plant, running sessions, e-stop latch."""
    manager: SessionManager = request.app.state.manager
    return {
        "status": "ok",
        "plant": request.app.state.settings.plant,
        "running_sessions": len(manager.running_ids()),
        "estop_latched": manager.estop_latched,
    }


# POST /api/auth/token, logout, passwords and stream tickets: backend/auth.py.


@router.get("/auth/me", response_model=Me, tags=["auth"])
def me(principal: CurrentUser) -> Me:
    return Me(username=principal.username, role=principal.role)


@router.get("/users", response_model=list[UserOut], tags=["users"])
def list_users(_: Admin, db: ReadDB) -> list[UserOut]:
    return [
        UserOut(id=u.id, username=u.username, role=u.role, created_at=u.created_at)
        for u in db.scalars(select(User).order_by(User.id))
    ]


@router.post("/users", response_model=UserOut, status_code=201, tags=["users"])
def add_user(body: UserIn, _: Admin, db: DB) -> UserOut:
    if db.scalar(select(User.id).where(User.username == body.username)) is not None:
        raise ConflictError(f"user.username = {body.username!r}: already taken")
    u = create_user(db, body.username, body.role, body.password)
    return UserOut(id=u.id, username=u.username, role=u.role, created_at=u.created_at)


# -- presets --------------------------------------------------------------------------------


@router.get("/presets", tags=["presets"])
def presets(_: CurrentUser) -> dict[str, Any]:
    """Impairment presets, exoskeleton configurations, controllers, and the allowed ranges."""
    return {
        "presets": {
            name: {
                joint: {
                    "stiffness_nm_per_rad": [list(r) for r in imp.stiffness_nm_per_rad],
                    "damping_nms_per_rad": [list(r) for r in imp.damping_nms_per_rad],
                }
                for joint, imp in joints.items()
            }
            for name, joints in PRESETS.items()
        },
        "exoskeletons": {
            name: {
                joint: mode.value
                for joint, mode in zip(("hip", "knee", "ankle"), modes, strict=True)
            }
            for name, modes in CONFIGURATIONS.items()
        },
        "range_of_motion_deg": {
            task: {j: list(r) for j, r in joints.items()}
            for task, joints in RANGE_OF_MOTION_DEG.items()
        },
        "controllers": list(CONTROLLER_KINDS),
        "controller_defaults": {kind: effective_parameters(kind, {}) for kind in CONTROLLER_KINDS},
        "bounds": {
            "alpha": {"therapist": list(CLINICAL_ALPHA_RANGE), "researcher": [0.0, 1e9]},
            "beta": {"therapist": list(CLINICAL_BETA_RANGE), "researcher": [0.0, 1e9]},
            "speed_kmh": list(SPEED_RANGE_KMH),
            "duration_s": list(DURATION_RANGE_S),
        },
        "defaults": {
            "alpha": effective_parameters("mpc", {})["alpha"],
            "beta": effective_parameters("mpc", {})["beta"],
            "speed_kmh": 1.9,
            "duration_s": 300.0,
            "preset": DEFAULT_PRESET,
            "exoskeleton": "knee",
            "controller": "mpc",
        },
    }


# -- patients -------------------------------------------------------------------------------


def _patient_out(p: Patient) -> PatientOut:
    return PatientOut(
        id=p.id,
        code=p.code,
        birth_year=p.birth_year,
        height_m=p.height_m,
        mass_kg=p.mass_kg,
        affected_side=p.affected_side,
        notes=p.impairment_notes,
        created_at=p.created_at,
    )


def _get_patient(db: Session, patient_id: int) -> Patient:
    patient = db.get(Patient, patient_id)
    if patient is None:
        raise NotFoundError(f"patient {patient_id} does not exist")
    return patient


@router.get("/patients", response_model=list[PatientOut], tags=["patients"])
def list_patients(_: Therapist, db: ReadDB) -> list[PatientOut]:
    return [_patient_out(p) for p in db.scalars(select(Patient).order_by(Patient.id))]


@router.post("/patients", response_model=PatientOut, status_code=201, tags=["patients"])
def add_patient(body: PatientIn, _: Therapist, db: DB) -> PatientOut:
    if db.scalar(select(Patient.id).where(Patient.code == body.code)) is not None:
        raise ConflictError(f"patient.code = {body.code!r}: already in use")
    patient = create_patient(
        db,
        body.code,
        birth_year=body.birth_year,
        affected_side=body.affected_side,
        impairment_notes=body.notes,
        height_m=body.height_m,
        mass_kg=body.mass_kg,
    )
    return _patient_out(patient)


@router.get("/patients/{patient_id}", response_model=PatientOut, tags=["patients"])
def read_patient(patient_id: PatientId, _: Therapist, db: ReadDB) -> PatientOut:
    return _patient_out(_get_patient(db, patient_id))


@router.patch("/patients/{patient_id}", response_model=PatientOut, tags=["patients"])
def edit_patient(patient_id: PatientId, body: PatientPatch, _: Therapist, db: DB) -> PatientOut:
    patient = _get_patient(db, patient_id)
    for name, value in body.model_dump(exclude_unset=True).items():
        setattr(patient, "impairment_notes" if name == "notes" else name, value)
    db.flush()
    return _patient_out(patient)


@router.get("/patients/{patient_id}/progress", tags=["patients"])
def read_progress(patient_id: PatientId, _: Therapist, db: ReadDB) -> dict[str, Any]:
    """Per-session summaries, trends per week and the change since the previous session."""
    return patient_progress(db, _get_patient(db, patient_id)).as_dict()


# -- sessions -------------------------------------------------------------------------------


@router.post("/sessions", response_model=SessionOut, status_code=201, tags=["sessions"])
def add_session(body: SessionIn, principal: Therapist, db: DB, manager: Manager) -> SessionOut:
    return manager.describe(manager.create(db, body, principal))


@router.get("/sessions", response_model=list[SessionOut], tags=["sessions"])
def list_sessions(
    _: Therapist,
    db: ReadDB,
    manager: Manager,
    patient_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    state: Annotated[
        str | None,
        Query(
            pattern=r"^(live|created|starting|running|paused|completed|aborted|interrupted)$",
            description="one state, or `live` for starting, running and paused (the "
            "dashboard reconnects to these after a reload)",
        ),
    ] = None,
) -> list[SessionOut]:
    stmt = select(TherapySession).order_by(TherapySession.id)
    if patient_id is not None:
        stmt = stmt.where(TherapySession.patient_id == patient_id)
    if state is not None:
        states = ["starting", "running", "paused"] if state == "live" else [state]
        stmt = stmt.where(TherapySession.state.in_(states))
    return [manager.describe(s) for s in db.scalars(stmt)]


def _session_out(manager: SessionManager, session_id: int) -> SessionOut:
    with manager.database.transaction() as db:
        return manager.describe(get_session(db, session_id))


@router.get("/sessions/{session_id}", response_model=SessionOut, tags=["sessions"])
def read_session(session_id: SessionId, _: Therapist, manager: Manager) -> SessionOut:
    return _session_out(manager, session_id)


def _lifecycle_route(action: str, doc: str) -> None:
    """``POST /api/sessions/{id}/<action>``: one manager call, then the session as it is now."""

    def handler(session_id: SessionId, principal: Therapist, manager: Manager) -> SessionOut:
        getattr(manager, action)(session_id, principal)
        return _session_out(manager, session_id)

    handler.__doc__ = doc
    router.add_api_route(
        f"/sessions/{{session_id}}/{action}",
        handler,
        methods=["POST"],
        response_model=SessionOut,
        tags=["control"],
        name=f"{action}_session",
        summary=f"{action.capitalize()} a session",
    )


for _action, _doc in (
    (
        "start",
        "Spawn the session's loop (created → starting → running by itself at its first tick).",
    ),
    ("pause", "Zero torque, keep ticking and recording (running → paused)."),
    ("resume", "Assist again (paused → running); refused while the e-stop is latched."),
    ("stop", "Zero torque, store the rest, end the session (completed; aborted if not started)."),
):
    _lifecycle_route(_action, _doc)


@router.patch("/sessions/{session_id}/weights", response_model=WeightsOut, tags=["control"])
def patch_weights(
    session_id: SessionId, body: WeightsIn, principal: Therapist, manager: Manager
) -> WeightsOut:
    """New α (tracking) and β (robot torque) weights, applied at the next tick boundary."""
    return WeightsOut(**manager.set_weights(session_id, body.alpha, body.beta, principal))


@router.patch("/sessions/{session_id}/controller", response_model=ControllerOut, tags=["control"])
def patch_controller(
    session_id: SessionId,
    principal: Researcher,
    manager: Manager,
    body: Annotated[
        dict[str, Any],
        Body(
            examples=[{"stiffness_max_nm_per_rad": 90, "horizon": 10, "learning_rate": 0.5}],
            description="Any keys of a scenario file's [controller] table (kind included).",
        ),
    ],
) -> ControllerOut:
    kind = body.get("kind")
    if isinstance(kind, str) and kind in CONTROLLER_KINDS:
        with manager.database.session() as db:  # 404 for an unknown session
            raw = dict(get_session(db, session_id).scenario or {}).get("raw", {})
        check_controller_acts(kind, exoskeleton_of(raw))  # 422 naming the joints it needs
    kind, params = manager.set_controller(session_id, body, principal)
    return ControllerOut(kind=kind, params=params)


@router.get("/controllers", tags=["presets"])
def controllers(_: CurrentUser) -> dict[str, Any]:
    """Per controller kind: its default parameters (what the form resets to when the kind
    changes: optimal's α is 1000, the MPC's 15000), whether it has α/β weights, and the joints
    it can drive (an exoskeleton actuating none of them is refused with a 422)."""
    from backend.plans import takes_weights

    return {
        kind: {
            "defaults": effective_parameters(kind, {}),
            "weights": takes_weights(kind),
            "acts_on": list(controller_joints(kind)),
        }
        for kind in CONTROLLER_KINDS
    }


SUGGESTION_STEPS = 10
"""The suggestion reads the mean of the patient's estimates over this many latest steps."""


@router.get("/sessions/{session_id}/suggestion", tags=["control"])
def read_suggestion(
    session_id: SessionId, _: Therapist, db: ReadDB, request: Request
) -> dict[str, Any]:
    """Suggested stiffness and damping per actuated joint (issue 17), from the session's stored
    per-step estimates of the patient (the mean of the latest 10 steps that have one) by the
    per-step optimum, with the settings in force beside it and the ``PATCH .../controller``
    body that applies it (which the installation limits and the stiffness-step rule still
    bound). A running or finished session; 409 before a step has been estimated."""
    from backend.limits import InstallationLimits
    from backend.plans import plan_for
    from controller.control.suggest import suggest_from_estimates
    from controller.model.conventions import JOINTS
    from sessions.repository import step_metrics

    session = get_session(db, session_id)
    index = {joint: i for i, joint in enumerate(JOINTS)}
    per_step: dict[int, tuple[Any, Any]] = {}
    for row in step_metrics(db, session_id):
        if row.patient_stiffness_nm_per_rad is None:
            continue
        k, b = per_step.setdefault(row.step, (np.full((3, 2), np.nan), np.full((3, 2), np.nan)))
        k[index[row.joint], row.subphase - 1] = row.patient_stiffness_nm_per_rad
        if row.patient_damping_nms_per_rad is not None:
            b[index[row.joint], row.subphase - 1] = row.patient_damping_nms_per_rad
    if not per_step:
        raise ConflictError(
            f"session {session_id}: no per-step estimate of the patient yet; the suggestion "
            "needs at least one finished step"
        )
    latest = sorted(per_step)[-SUGGESTION_STEPS:]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a joint nobody estimated stays NaN
        k_user = np.nanmean([per_step[s][0] for s in latest], axis=0)
        b_user = np.nanmean([per_step[s][1] for s in latest], axis=0)
    settings = request.app.state.settings
    setup = plan_for(session, settings).scenario.setup
    kind = session.controller_kind
    in_force = effective_parameters(kind, dict(session.controller_params))
    damping = np.atleast_1d(np.asarray(in_force.get("damping_nms_per_rad", 2.0), dtype=float))
    k_cap = min(
        InstallationLimits.from_settings(settings).stiffness_max_nm_per_rad,
        float(in_force.get("stiffness_max_nm_per_rad", 150.0)),
    )
    found = suggest_from_estimates(
        setup, k_user, b_user, len(latest), k_cap, float(damping.max())
    ).as_dict()
    stiffness = [
        found["joints"][j]["stiffness_nm_per_rad"] if j in found["joints"] else 0.0 for j in JOINTS
    ]
    return {
        "session_id": session_id,
        **found,
        "in_force": {
            "controller": kind,
            "stiffness_nm_per_rad": in_force.get("stiffness_nm_per_rad"),
            "damping_nms_per_rad": in_force.get("damping_nms_per_rad"),
            "alpha": in_force.get("alpha"),
            "beta": in_force.get("beta"),
        },
        "apply": {"stiffness_nm_per_rad": stiffness, "damping_nms_per_rad": float(damping.max())},
    }


@router.post("/estop", response_model=EStopOut, tags=["control"])
async def estop(principal: SignedUser, manager: Manager, response: Response) -> EStopOut:
    """Zero torque on every running or starting session from its next tick; latched (on
    disk, across restarts) until reset. Runs on the event loop: no database, no worker
    thread; the audit entry is written afterwards. The reply's ``Server-Timing`` (``estop``,
    ms) is the handler's own time, so a slow reply can be told from a slow queue before it."""
    started = time.perf_counter()
    generations = manager.estop(principal)  # every loop's word is set: zero torque now
    ticks, durable = await asyncio.gather(
        manager.estop_ticks(generations), manager.persist_latch(LATCH_REPLY_WAIT_S)
    )
    state = manager.latch.state
    response.headers["Server-Timing"] = f"estop;dur={1e3 * (time.perf_counter() - started):.1f}"
    return EStopOut(
        latched=True,
        sessions=sorted(generations),
        ticks=ticks,
        by=state.by,
        at=state.at,
        durable=durable,
    )


@router.get("/estop", response_model=EStopOut, tags=["control"])
async def estop_state(_: SignedUser, manager: Manager) -> EStopOut:
    state = manager.latch.state
    return EStopOut(latched=state.latched, by=state.by or None, at=state.at or None)


@router.post("/estop/reset", response_model=EStopOut, tags=["control"])
async def estop_reset(principal: Therapist, manager: Manager) -> EStopOut:
    """Clear the e-stop latch only: assistance ramps back in; a session's own safety stops
    stay until ``POST /api/sessions/{id}/safety/reset``."""
    ids = manager.estop_reset(principal)
    await manager.persist_latch()
    state = manager.latch.state
    return EStopOut(latched=False, sessions=ids, by=state.by, at=state.at)


@router.post("/sessions/{session_id}/safety/reset", response_model=SafetyResetOut, tags=["control"])
def safety_reset(
    session_id: SessionId, body: SafetyResetIn, principal: Therapist, manager: Manager
) -> SafetyResetOut:
    """Clear this session's own safety stops (range of motion, velocity, drive fault …), with
    the reason on record; never the e-stop."""
    message = manager.safety_reset(session_id, body.reason, principal)
    return SafetyResetOut(session_id=session_id, message=message)


# -- reports --------------------------------------------------------------------------------


def _text(write: Any, db: Session, session_id: SessionId, media: str, name: str) -> Response:
    get_session(db, session_id)
    buffer = io.StringIO()
    write(db, session_id, buffer)
    return Response(
        buffer.getvalue(),
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )


@router.get("/sessions/{session_id}/report.json", tags=["reports"])
def report_json(session_id: SessionId, _: Therapist, db: ReadDB) -> Response:
    return _text(write_json, db, session_id, "application/json", f"session-{session_id}.json")


@router.get("/sessions/{session_id}/report.csv", tags=["reports"])
def report_csv(session_id: SessionId, _: Therapist, db: ReadDB) -> Response:
    return _text(write_metrics_csv, db, session_id, "text/csv", f"session-{session_id}-metrics.csv")


@router.get("/sessions/{session_id}/telemetry.csv", tags=["reports"])
def telemetry_csv(session_id: SessionId, _: Therapist, request: Request) -> StreamingResponse:
    """Every recorded frame, streamed chunk by chunk (constant memory for any length)."""
    database = _database(request)
    with database.session() as db:
        get_session(db, session_id)  # 404 before anything is sent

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
    tags=["reports"],
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def telemetry_mcap(session_id: SessionId, _: Therapist, db: ReadDB) -> FileResponse:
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
    return FileResponse(
        tmp.name,
        media_type="application/octet-stream",
        filename=f"session-{session_id}.mcap",
        background=BackgroundTask(FilePath(tmp.name).unlink, missing_ok=True),
    )


# -- research: what-if replay -----------------------------------------------------------------


@router.post(
    "/sessions/{session_id}/replay",
    response_model=JobOut,
    status_code=202,
    tags=["research"],
)
def start_replay(
    session_id: SessionId, body: ReplayIn, _: Researcher, db: ReadDB, response: Response
) -> JobOut:
    """Re-simulate a recorded session (its patient's impedance step by step) under other
    weights or another controller. Answers at once with a job; poll ``GET /api/replays/{id}``
    until ``state`` is ``done`` (``result``: predicted metrics beside the recorded ones, as
    ``exotutor replay --json``) or ``failed``."""
    from sessions.replay import plan_replay, run_replay

    plan = plan_replay(db, session_id, alpha=body.alpha, beta=body.beta, controller=body.controller)
    job = JOBS.submit("replay", session_id, run_replay, plan)
    response.headers["Location"] = f"/api/replays/{job.id}"
    return job.out()


@router.get("/replays/{job_id}", response_model=JobOut, tags=["research"])
def read_replay(
    job_id: Annotated[str, Path(min_length=1, max_length=64, description="A replay job's id")],
    _: Researcher,
) -> JobOut:
    """A replay job: ``queued``, ``running``, ``done`` (with ``result``) or ``failed``."""
    job = JOBS.get(job_id)
    if job is None:
        raise NotFoundError(f"replay job {job_id!r} does not exist (or was forgotten)")
    return job.out()


@router.get("/sessions/{session_id}/report.pdf", tags=["reports"])
def report_pdf(session_id: SessionId, _: Therapist, request: Request) -> Response:
    """The two-page clinical report, built once and then served from the store
    (:mod:`sessions.report_cache`); ``report-technical.pdf`` has every detail."""
    built = cached_report(_database(request), session_id, "clinical")
    return Response(
        built.data,
        media_type="application/pdf",
        headers={
            "Content-Disposition": f'attachment; filename="session-{session_id}.pdf"',
            "X-Report-Pages": str(built.pages),
            "X-Report-Cached": "true" if built.cached else "false",
            "X-Report-Build-Seconds": f"{built.build_s:.2f}",
        },
    )


# -- the 3D view ----------------------------------------------------------------------------


@router.get("/viewer", response_model=ViewerOut, tags=["server"])
def viewer(request: Request, response: Response, principal: CurrentUser) -> ViewerOut:
    """The 3D leg view for the dashboard's iframe: on this server's origin, behind this
    login (a cookie scoped to ``/viewer`` is set; see :mod:`backend.viewer_proxy`)."""
    view = getattr(request.app.state, "viewer", None)
    if view is None:
        return ViewerOut(enabled=False)
    response.set_cookie(
        COOKIE,
        viewer_cookie(request.app.state.secret_key, principal),
        max_age=COOKIE_TTL_S,
        path="/viewer",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )
    scheme = "wss" if request.url.scheme == "https" else "ws"
    host = request.headers.get("host", f"{request.url.hostname}:{request.url.port}")
    return ViewerOut(
        enabled=True,
        port=view.port,
        url=f"/viewer/?websocket={scheme}://{host}/viewer/ws&hideViserLogo",
        session_id=request.app.state.manager.viewed_session(),
    )
