"""Telemetry rows of the loop as the dashboard's frames (the WebSocket contract).

A frame (JSON form)::

    {"t": s, "sent_at": unix s, "tick": n, "loop_tick": n, "step": n, "phase_pct": float,
     "gait_phase": "stance"|"swing", "run_state": str,
     "safety": {"state": "ok"|"warning"|"stopped"|"estop", "events": [str, ...],
                "event_details": [{"kind", "priority", "joint", "value", "limit", "t_s",
                                   "message"}, ...],
                "priority": "high"|"medium"|"low"|null,
                "notices": [{"kind", "priority", "joint", "value", "limit", "t_s",
                             "message"}, ...]},
     "cost": {"tracking": α Σ e², "torque": effort term},
     "assistance_scale": 0-1,
     "figures": {"steps", "walking_time_s", "cadence_steps_per_min", "distance_m",
                 "assistance_pct", "t_s"},
     "joints": {"knee": {"q_deg", "q_ref_deg", "tau_robot_nm", "tau_user_est_nm",
                         "k_robot_nm_per_rad", "k_user_est_nm_per_rad", "k_driver"}, ...}}

``tick`` is the row's tick within its step; ``loop_tick`` is the loop's tick count of the status
the frame's ``run_state``, ``safety`` and ``assistance_scale`` were read from (the same counter
as ``live.tick`` in ``GET /api/sessions/{id}`` and the e-stop reply's acknowledged ``tick``): a
screen orders its safety badge by it, so an older message never overwrites a newer state.

``k_driver`` is the cost term that moved the joint's stiffness at this tick and which way
(:data:`controller.runtime.telemetry.DRIVER_CODES`: the sign is the direction, 1 the tracking
term, 2 the effort term, 0 held or a controller that explains nothing).

``gait_phase`` marks the assisted leg's stance and swing (a frame's sub-phase 0 is stance).
``figures`` are the session's counters (:mod:`sessions.live_figures`), the same on every socket.

Angles are clinical degrees (:mod:`controller.model.conventions`), torques N m in the model
convention. ``cost`` is the stage cost of the tick in the formulation the controller runs: the
tracking term α Σ e² and, for ``cost = "seed"`` (seed 002 eq. 6.6), β Σ τ² of the whole robot
torque, or for the default ``cost = "assist"`` β Σ K² (e² + tol²), the spring torque and the
stiffness priced at the error tolerance (:mod:`controller.control.mpc`), over the actuated
joints. Values that are unknown (no estimator yet, no measurement) are ``null``.

Alarms by priority (IEC 60601-1-8, :data:`controller.runtime.alarms.EVENT_PRIORITY`):
``safety.priority`` is the most urgent condition standing (``high``: stopped or e-stop;
``medium``: a limit is changing the command, state ``warning``; ``low``: a notice stands);
``safety.notices`` are the low-priority conditions standing now (ROM warnings, which set and
clear with hysteresis in the supervisor), kept by a :class:`NoticeBoard` from the events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.model.conventions import JOINTS, model_rad_to_clinical_deg
from controller.runtime.alarms import CLEAR_KINDS, EVENT_PRIORITY
from controller.runtime.safety import SafetyEvent, rom_warning_text
from controller.runtime.telemetry import PACKED_COLUMNS

_COL = {name: i for i, name in enumerate(PACKED_COLUMNS)}


def _cols(field_name: str) -> list[int]:
    return [_COL[f"{field_name}[{j}]"] for j in JOINTS]


_Q, _QREF = _cols("q_rad"), _cols("q_desired_rad")
_TAU, _TAU_CMD = _cols("tau_robot_nm"), _cols("tau_command_nm")
_TAU_USER, _K_ROBOT = _cols("tau_user_estimate_nm"), _cols("robot_stiffness_nm_per_rad")
_DRIVER = _cols("stiffness_driver")
_T, _STEP, _TICK = _COL["t_s"], _COL["step"], _COL["tick"]
_PHASE, _SUB = _COL["phase"], _COL["subphase"]


def _number(x: float, digits: int = 4) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


@dataclass
class FrameContext:
    """What a frame needs besides the row: the session's joints, weights, estimates, safety."""

    present: Sequence[str]
    active: NDArray[np.bool_]
    alpha: float = 0.0
    beta: float = 0.0
    cost: str = "assist"
    """The controller's formulation of the effort term (``assist`` or ``seed``)."""
    error_tolerance_rad: float = 0.0
    k_user_est_nm_per_rad: NDArray[np.float64] | None = None
    """Latest per-step estimate of the patient's stiffness, (3, 2): joint x sub-phase."""
    run_state: str = "running"
    safety_state: str = "ok"
    loop_tick: int = 0
    """The loop's tick count of the status ``run_state`` and ``safety_state`` come from."""
    assistance_scale: float = 1.0
    events: list[str] = field(default_factory=list)
    event_details: list[dict[str, Any]] = field(default_factory=list)
    """The same events as :attr:`events`, with kind, joint, value, limit and time (a screen
    words them from the vocabulary and counts the repeats of one kind at one joint)."""
    notices: list[dict[str, Any]] = field(default_factory=list)
    """The low-priority conditions standing (:meth:`NoticeBoard.active`)."""
    figures: dict[str, Any] | None = None
    """The session's counters (:meth:`sessions.live_figures.LiveFigures.snapshot`)."""


def event_json(event: SafetyEvent) -> dict[str, Any]:
    """A safety event as JSON, with its priority (``high``/``medium``/``low``/``info``)."""
    return {
        "kind": event.kind,
        "priority": event.priority,
        "joint": event.joint or None,
        "value": _number(event.value, 3),
        "limit": _number(event.limit, 3),
        "t_s": _number(event.t_s, 4),
        "message": event.message,
    }


class NoticeBoard:
    """The low-priority notices standing in one session, followed from its events: a
    ``rom_warning`` puts one up per joint, its ``rom_warning_cleared`` (the supervisor's
    hysteresis) or a ``reset`` takes it down. Fed by the pump thread, read by the sockets.

    Args:
        actuated: the joints the exoskeleton drives (a passive joint's notice says so: the
            state channel carries kind, joint, value and limit, not the loop's sentence).
    """

    def __init__(self, actuated: Sequence[str] = JOINTS) -> None:
        self._actuated = tuple(actuated)
        self._standing: dict[tuple[str, str], dict[str, Any]] = {}

    def update(self, event: SafetyEvent) -> None:
        if event.kind == "reset":
            self._standing = {}
        elif event.kind in CLEAR_KINDS:
            kind = event.kind.removesuffix("_cleared")
            self._standing = {k: v for k, v in self._standing.items() if k != (kind, event.joint)}
        elif EVENT_PRIORITY.get(event.kind) == "low" and event.kind.startswith("rom_"):
            notice = event_json(event)
            if event.kind == "rom_warning" and event.joint:
                actuated = event.joint in self._actuated
                notice["message"] = rom_warning_text(
                    event.joint, event.value, event.limit, actuated
                )
            self._standing = {**self._standing, (event.kind, event.joint): notice}

    def active(self) -> list[dict[str, Any]]:
        """The standing notices, oldest first (a copy: a new dict replaces the old one)."""
        return list(self._standing.values())


def safety_priority(state: str, notices: Sequence[object]) -> str | None:
    """The most urgent condition standing: ``high``, ``medium``, ``low`` or None."""
    if state in ("stopped", "estop"):
        return "high"
    if state == "warning":
        return "medium"
    return "low" if notices else None


def stage_cost(
    row: NDArray[np.floating],
    active: NDArray[np.bool_],
    alpha: float,
    beta: float,
    cost: str = "seed",
    error_tolerance_rad: float = 0.0,
) -> tuple[float, float]:
    """(tracking, effort) over the actuated joints of one row (rad, N m): α Σ e² and either
    β Σ τ² (``seed``) or β Σ K² (e² + tol²) (``assist``)."""
    e = np.asarray(row[_Q], float) - np.asarray(row[_QREF], float)
    if cost == "assist":
        k = np.asarray(row[_K_ROBOT], float)
        effort = k * k * (e * e + error_tolerance_rad**2)
    else:
        tau = np.asarray(row[_TAU_CMD], float)
        effort = tau * tau
    return (
        float(alpha * np.sum(np.where(active, e * e, 0.0))),
        float(beta * np.sum(np.where(active, effort, 0.0))),
    )


def frame_json(row: NDArray[np.floating], ctx: FrameContext, sent_at: float) -> dict[str, Any]:
    """One packed telemetry row (:data:`controller.runtime.telemetry.PACKED_COLUMNS`) as a frame."""
    q_deg = model_rad_to_clinical_deg(np.asarray(row[_Q], float))
    q_ref_deg = model_rad_to_clinical_deg(np.asarray(row[_QREF], float))
    stance = int(row[_SUB]) == 0
    sub = min(max(int(row[_SUB]), 1), 2) - 1
    joints: dict[str, dict[str, float | None]] = {}
    for j in ctx.present:
        i = JOINTS.index(j)
        k_user = None
        if ctx.k_user_est_nm_per_rad is not None and not stance:
            k_user = _number(ctx.k_user_est_nm_per_rad[i, sub], 2)
        joints[j] = {
            "q_deg": _number(q_deg[i], 3),
            "q_ref_deg": _number(q_ref_deg[i], 3),
            "tau_robot_nm": _number(row[_TAU[i]], 3),
            "tau_command_nm": _number(row[_TAU_CMD[i]], 3),
            "tau_user_est_nm": _number(row[_TAU_USER[i]], 3),
            "k_robot_nm_per_rad": _number(row[_K_ROBOT[i]], 2),
            "k_user_est_nm_per_rad": k_user,
            "k_driver": int(row[_DRIVER[i]]) if math.isfinite(row[_DRIVER[i]]) else 0,
        }
    tracking, torque = stage_cost(
        row, ctx.active, ctx.alpha, ctx.beta, ctx.cost, ctx.error_tolerance_rad
    )
    return {
        "t": _number(row[_T], 4),
        "sent_at": sent_at,
        "tick": int(row[_TICK]),
        "loop_tick": ctx.loop_tick,
        "step": int(row[_STEP]),
        "phase_pct": _number(100.0 * row[_PHASE], 2),
        "gait_phase": "stance" if stance else "swing",
        "run_state": ctx.run_state,
        "safety": {
            "state": ctx.safety_state,
            "events": list(ctx.events),
            "event_details": list(ctx.event_details),
            "priority": safety_priority(ctx.safety_state, ctx.notices),
            "notices": list(ctx.notices),
        },
        "cost": {"tracking": _number(tracking, 6), "torque": _number(torque, 6)},
        "assistance_scale": _number(ctx.assistance_scale, 3),
        "figures": ctx.figures,
        "joints": joints,
    }


def decimate(
    rows: NDArray[np.float32], next_t_s: float, period_s: float
) -> tuple[NDArray[np.float32], float]:
    """The rows on a client's frame grid (one per ``period_s`` of loop time) and the next slot.

    Decimating by loop time, not by row count, keeps the rate a client asked for whatever
    batches the reads happen to return.
    """
    keep: list[int] = []
    t_next = next_t_s
    times = rows[:, _T]
    # loop times are float32 in the shared memory: a row on the grid may read a few ulps
    # early, which must not push it (and the grid) a whole tick late
    slack = 4.0 * np.spacing(np.abs(times).astype(np.float32)).astype(float) + 1e-9
    for i, t in enumerate(times):
        if t + slack[i] >= t_next:
            keep.append(i)
            # On the grid while in step; a reader that fell behind restarts it from this row.
            t_next = t_next + period_s if t - t_next < period_s else float(t) + period_s
    return rows[keep], t_next
