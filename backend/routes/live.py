"""Driving a session while it runs: start, pause, resume and stop; the weights and the
controller changed live; the suggested settings from the patient's estimates; the e-stop and
its reset; clearing a session's own safety stops.

Handlers are plain ``def`` (FastAPI runs them in its thread pool): starting a session spawns
a process, and no call may hold up the event loop that streams telemetry. The e-stop's are
``async`` and touch neither the database nor a worker thread (see :func:`estop`).
"""

from __future__ import annotations

import time
import warnings
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Request, Response

from backend.deps import (
    AppSettings,
    HereSession,
    Manager,
    ReadDB,
    Researcher,
    SignedUser,
    Therapist,
    VisibleSession,
)
from backend.errors import ConflictError
from backend.estop import SENT_KEY
from backend.estop_forward import FORWARDED_HEADER, forward, not_reached
from backend.estop_http import DIRECT_PATH
from backend.manager import SessionManager
from backend.routes.sessions import session_out
from backend.schemas import (
    ControllerOut,
    EStopOut,
    SafetyResetIn,
    SafetyResetOut,
    SessionOut,
    WeightsIn,
    WeightsOut,
)
from backend.settings import Settings
from controller.control.base import CONTROLLER_KINDS, check_controller_acts
from controller.model.impedance import SEED_DAMPING_ON
from controller.sim.scenario import exoskeleton_of
from sessions.outcomes import default_stiffness_ceiling
from sessions.repository import effective_parameters, get_session

router = APIRouter(prefix="/api", tags=["live"])


def _lifecycle_route(action: str, doc: str) -> None:
    """``POST /api/sessions/{id}/<action>``: one manager call, then the session as it is now."""

    def handler(session_id: HereSession, principal: Therapist, manager: Manager) -> SessionOut:
        getattr(manager, action)(session_id, principal)
        return session_out(manager, session_id)

    handler.__doc__ = doc
    router.add_api_route(
        f"/sessions/{{session_id}}/{action}",
        handler,
        methods=["POST"],
        response_model=SessionOut,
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


@router.patch("/sessions/{session_id}/weights", response_model=WeightsOut)
def patch_weights(
    session_id: HereSession, body: WeightsIn, principal: Therapist, manager: Manager
) -> WeightsOut:
    """New α (tracking) and β (robot torque) weights, applied at the next tick boundary."""
    return WeightsOut(**manager.changes.set_weights(session_id, body.alpha, body.beta, principal))


@router.patch("/sessions/{session_id}/controller", response_model=ControllerOut)
def patch_controller(
    session_id: HereSession,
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
    kind, params = manager.changes.set_controller(session_id, body, principal)
    return ControllerOut(kind=kind, params=params)


SUGGESTION_STEPS = 10
"""The suggestion reads the mean of the patient's estimates over this many latest steps."""


@router.get("/sessions/{session_id}/suggestion")
def read_suggestion(
    session_id: VisibleSession, _: Therapist, db: ReadDB, settings: AppSettings, manager: Manager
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
    setup = plan_for(session, settings).scenario.setup
    kind = session.controller_kind
    in_force = effective_parameters(kind, dict(session.controller_params))
    damping = np.atleast_1d(np.asarray(in_force.get("damping_nms_per_rad", 2.0), dtype=float))
    k_cap = min(
        InstallationLimits.from_settings(settings).stiffness_max_nm_per_rad,
        float(in_force.get("stiffness_max_nm_per_rad", default_stiffness_ceiling())),
    )
    law = str(in_force.get("damping_on", SEED_DAMPING_ON))  # the law the settings are for
    found = suggest_from_estimates(
        setup, k_user, b_user, len(latest), k_cap, float(damping.max()), damping_on=law
    ).as_dict()
    stiffness = [
        found["joints"][j]["stiffness_nm_per_rad"] if j in found["joints"] else 0.0 for j in JOINTS
    ]
    apply = {"stiffness_nm_per_rad": stiffness, "damping_nms_per_rad": float(damping.max())}
    note = None
    reachable = manager.changes.stiffness_reachable(session_id, stiffness)
    if reachable is not None and np.any(reachable < np.asarray(stiffness) - 1e-9):
        apply["stiffness_nm_per_rad"] = [round(float(k), 1) for k in reachable]
        note = (
            "a live change raises the stiffness at most "
            f"{settings.stiffness_step_limit_nm_per_rad:g} N·m/rad at a time: this applies "
            "the first step; apply again for the rest"
        )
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
        "apply": apply,
        "apply_note": note,
    }


def direct_url(request: Request, manager: SessionManager, settings: Settings) -> str | None:
    """Where a page presses the e-stop through the listener's own door (None: no door): the
    door's port on the host the page reached, or behind a proxy the path it routes there."""
    port = manager.estop.direct_port
    if port is None:
        return None
    if settings.behind_proxy:
        return DIRECT_PATH
    host = request.url.hostname or "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    return f"{request.url.scheme}://{host}:{port}{DIRECT_PATH}"


@router.post("/estop", response_model=EStopOut)
async def estop(
    principal: SignedUser,
    manager: Manager,
    settings: AppSettings,
    request: Request,
    response: Response,
) -> EStopOut:
    """Zero torque on every running or starting session from its next tick; latched (on
    disk, across restarts) until reset. The handler's first act is one message to the e-stop
    listener process, which sets every loop's word; then it waits, asynchronously, for the
    loops' acknowledgements (no database, no worker thread; the audit entry is written
    afterwards). The reply's ``Server-Timing`` (``estop``,
    ms) is the handler's own time, so a slow reply can be told from a slow queue before it.

    Then the press is sent on to every other server of the database (``servers``: what each
    answered; ``not_reached``: the ones that did not take it), unless it came from one."""
    started = time.perf_counter()
    origin = request.headers.get(FORWARDED_HEADER)
    pressed = await manager.estop.press(principal, request.scope.get(SENT_KEY), origin)
    response.headers["Server-Timing"] = f"estop;dur={1e3 * (time.perf_counter() - started):.1f}"
    servers = {}
    if origin is None:
        peers = manager.fleet.peers()
        key = str(request.app.state.secret_key)  # the servers of one database share it
        servers = await forward(manager.fleet, peers, "/api/estop", key, principal)
    return EStopOut(
        latched=True,
        sessions=pressed.sessions,
        ticks=pressed.ticks,
        by=pressed.latch.by,
        at=pressed.latch.at,
        durable=pressed.durable,
        acknowledged=pressed.acknowledged,
        received_ns=pressed.received_ns,
        set_ns=pressed.set_ns,
        via=pressed.via,
        generations=pressed.generations,
        direct_url=direct_url(request, manager, settings),
        servers=servers,
        not_reached=not_reached(servers),
    )


@router.get("/estop", response_model=EStopOut)
async def estop_state(
    _: SignedUser, manager: Manager, settings: AppSettings, request: Request
) -> EStopOut:
    """The latch, whether it is on disk yet (``durable``), and what each running loop last
    acknowledged (a press from the hardware button is followed to its tick here)."""
    state = manager.estop.state
    return EStopOut(
        latched=state.latched,
        by=state.by or None,
        at=state.at or None,
        durable=manager.estop.on_disk,
        acknowledged=manager.estop.acknowledgements(),
        direct_url=direct_url(request, manager, settings),
    )


@router.post("/estop/reset", response_model=EStopOut)
async def estop_reset(principal: Therapist, manager: Manager) -> EStopOut:
    """Clear the e-stop latch only: assistance ramps back in; a session's own safety stops
    stay until ``POST /api/sessions/{id}/safety/reset``."""
    ids = await manager.estop.reset(principal)
    state = manager.estop.state
    return EStopOut(latched=False, sessions=ids, by=state.by, at=state.at)


@router.post("/sessions/{session_id}/safety/reset", response_model=SafetyResetOut)
def safety_reset(
    session_id: HereSession, body: SafetyResetIn, principal: Therapist, manager: Manager
) -> SafetyResetOut:
    """Clear this session's own safety stops (range of motion, velocity, drive fault …), with
    the reason on record; never the e-stop."""
    message = manager.safety_reset(session_id, body.reason, principal)
    return SafetyResetOut(session_id=session_id, message=message)
