"""What a session achieved, in a clinician's words: the figures of the end-of-session
summary, the clinical report, the comparison of two sessions and the FHIR export.

Everything here comes from the stored per-step metrics (cheap: one row per step, sub-phase
and joint), never from the raw telemetry, so the summary of a session and of every earlier
session of the patient is a few queries.

* **gait cycles**: finished swings of the assisted leg (one per gait cycle, the store's
  ``step``); **steps** count both legs' heel strikes, and **walking time** is loop time from
  the first frame to the last, as the server counted them live for every screen
  (:mod:`sessions.live_figures`, stored with the session as ``figures``). A session recorded
  without them (simulated, or older) counts two steps per gait cycle and the time from the
  first step's start to the last step's end. Pauses count: a paused session keeps the gait
  going with the robot transparent;
* **cadence**: steps (both legs) per minute of walking time; **distance**: the treadmill's, speed ×
  walking time;
* **patient effort** per actuated joint: the patient's share of the joint torque,
  ``τ_user RMS / (τ_user RMS + τ_robot RMS)`` over the session's swing phases (seed 002 eqs.
  5.2–5.3; the patient's torque is the estimator's in a live session, the simulator's in a
  simulated one), and the **robot's share** the rest;
* **assistance level**: the robot's mean stiffness as a share of the controller's ceiling
  (``stiffness_max_nm_per_rad``; :func:`default_stiffness_ceiling` where the controller has
  none), what a Lokomat calls its guidance force;
* **E_RMS**: the tracking error of seed 002 eq. 5.1 per joint, over the whole swing phase.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.control.base import STIFFNESS_CEILING_NM_PER_RAD
from controller.control.names import clinical_name
from controller.runtime.alarms import (
    CLEAR_KINDS,
    EVENT_WORDS,
    ROBOT_STOP_KINDS,
    STOP_KINDS,
    event_sentence,
)
from sessions.formatting import MISSING, format_number
from sessions.models import ParameterChange, SafetyEvent, TherapySession
from sessions.progress import (
    JointSeries,
    active_joints,
    effort_share_pct,
    present_joints,
    step_series,
    summarize_series,
)
from sessions.repository import get_session

CONTROLLER_WORDS = {
    "transparent": "the robot follows the leg and gives no help",
    "fixed": "the robot pulls towards the normal pattern with a constant stiffness",
    "optimal": "the least help that keeps the leg on the pattern, adjusted after every step",
    "mpc": "the least help that keeps the leg on the pattern, adjusted every 5 ms",
    "oscillator": "hip assistance timed by the patient's own rhythm",
}
"""What each controller does, after its one name (:func:`controller_words`)."""


def controller_words(kind: str) -> str:
    """``"assist-as-needed (MPC): the least help …"``: the kind's clinical name
    (:mod:`controller.control.names`), then what it does."""
    what = CONTROLLER_WORDS.get(kind)
    return clinical_name(kind) + (f": {what}" if what else "")


UNASSISTED_FROM = frozenset(ROBOT_STOP_KINDS) | {"paused", "link_loss"}
"""Events after which the robot gives no help until a Resume (or the link's return)."""

GROUP_GAP_S = 5.0
"""Changes of one parameter less than this apart are one adjustment (a slider drag)."""


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def default_stiffness_ceiling() -> float:
    """The assistance level's 100 % for controllers without a stiffness ceiling of their own:
    the optimising controllers' default ``stiffness_max_nm_per_rad``, N m/rad (the
    controllers' own constant, so the report, the API and the dashboard follow it)."""
    return STIFFNESS_CEILING_NM_PER_RAD


def stiffness_ceiling(session: TherapySession) -> float:
    """The stiffness that counts as 100 % assistance for this session's controller."""
    return ceiling_of_params(session.controller_params)


def ceiling_of_params(params: Mapping[str, Any] | None) -> float:
    """:func:`stiffness_ceiling` from a controller's parameters (a running session's)."""
    fallback = default_stiffness_ceiling()
    k_max = dict(params or {}).get("stiffness_max_nm_per_rad")
    try:
        value = float(k_max) if k_max is not None else fallback
    except (TypeError, ValueError):
        value = fallback
    return value if value > 0 else fallback


@dataclass(frozen=True, slots=True)
class JointOutcome:
    """One joint over a session. None: not measured (or not actuated, for the robot's share)."""

    joint: str
    actuated: bool
    e_rms_deg: float | None
    tau_user_rms_nm: float | None
    tau_robot_rms_nm: float | None
    effort_pct: float | None
    robot_share_pct: float | None
    assistance_pct: float | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "actuated": self.actuated,
            "e_rms_deg": self.e_rms_deg,
            "tau_user_rms_nm": self.tau_user_rms_nm,
            "tau_robot_rms_nm": self.tau_robot_rms_nm,
            "effort_pct": self.effort_pct,
            "robot_share_pct": self.robot_share_pct,
            "assistance_pct": self.assistance_pct,
        }


@dataclass(frozen=True, slots=True)
class SessionOutcome:
    """One session's figures (see the module docstring for each one's meaning)."""

    session_id: int
    state: str
    controller_kind: str
    started_at: datetime | None
    ended_at: datetime | None
    duration_s: float | None
    walking_time_s: float | None
    gait_cycles: int
    steps: int
    cadence_steps_per_min: float | None
    distance_m: float | None
    speed_kmh: float | None
    assistance_pct: float | None
    effort_pct: float | None
    joints: dict[str, JointOutcome] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "state": self.state,
            "controller_kind": self.controller_kind,
            "controller_name": clinical_name(self.controller_kind),
            "started_at": None if self.started_at is None else self.started_at.isoformat(),
            "ended_at": None if self.ended_at is None else self.ended_at.isoformat(),
            "duration_s": self.duration_s,
            "walking_time_s": self.walking_time_s,
            "gait_cycles": self.gait_cycles,
            "steps": self.steps,
            "cadence_steps_per_min": self.cadence_steps_per_min,
            "distance_m": self.distance_m,
            "speed_kmh": self.speed_kmh,
            "assistance_pct": self.assistance_pct,
            "effort_pct": self.effort_pct,
            "joints": {j: o.as_dict() for j, o in self.joints.items()},
        }


def walking_time_s(series: Iterable[JointSeries]) -> float | None:
    """Loop time from the first step's start to the last one's end (the last step is taken
    as long as the median step)."""
    for s in series:
        t = s.t_start_s[np.isfinite(s.t_start_s)]
        if t.size == 0:
            continue
        if t.size == 1:
            return None
        step = float(np.median(np.diff(t)))
        return float(t[-1] - t[0] + step)
    return None


def _mean(values: Sequence[float | None]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else None


def session_outcome(
    db: Session, session: TherapySession, series: dict[str, JointSeries] | None = None
) -> SessionOutcome:
    """The figures of one session (``series``: its :func:`step_series`, if already read)."""
    series = step_series(db, session.id) if series is None else series
    active = set(active_joints(session.exoskeleton_configuration))
    ceiling = stiffness_ceiling(session)
    joints: dict[str, JointOutcome] = {}
    for joint in present_joints(session.exoskeleton_configuration):
        s = series.get(joint)
        if s is None:
            continue
        figures = summarize_series(s)
        user, robot = figures.tau_user_rms_nm, figures.tau_robot_rms_nm
        actuated = joint in active
        k = s.robot_stiffness_nm_per_rad[np.isfinite(s.robot_stiffness_nm_per_rad)]
        effort = effort_share_pct(user, robot) if actuated else None
        joints[joint] = JointOutcome(
            joint=joint,
            actuated=actuated,
            e_rms_deg=figures.e_rms_deg,
            tau_user_rms_nm=user,
            tau_robot_rms_nm=robot if actuated else None,
            effort_pct=effort,
            robot_share_pct=None if effort is None else 100.0 - effort,
            assistance_pct=(100.0 * float(k.mean()) / ceiling) if actuated and k.size else None,
        )
    cycles = max((len(s.step) for s in series.values()), default=0)
    steps, walking = 2 * cycles, walking_time_s(series.values())
    counted = session.figures or {}
    if counted.get("walking_time_s"):  # what the server counted live: every screen showed it
        steps, walking = int(counted["steps"]), float(counted["walking_time_s"])
    stored = dict(session.scenario or {})
    speed = _finite(stored.get("speed_kmh")) if stored.get("speed_kmh") is not None else None
    duration = None
    if session.started_at is not None and session.ended_at is not None:
        duration = (session.ended_at - session.started_at).total_seconds()
    actuated_joints = [o for o in joints.values() if o.actuated]
    return SessionOutcome(
        session_id=session.id,
        state=session.state,
        controller_kind=session.controller_kind,
        started_at=session.started_at,
        ended_at=session.ended_at,
        duration_s=duration,
        walking_time_s=walking,
        gait_cycles=cycles,
        steps=steps,
        cadence_steps_per_min=(60.0 * steps / walking) if walking else None,
        distance_m=(speed / 3.6 * walking) if walking and speed else None,
        speed_kmh=speed,
        assistance_pct=_mean([o.assistance_pct for o in actuated_joints]),
        effort_pct=_mean([o.effort_pct for o in actuated_joints]),
        joints=joints,
    )


def earlier_sessions(db: Session, session: TherapySession) -> list[TherapySession]:
    """The patient's sessions that started before this one, oldest first."""
    if session.started_at is None:
        return []
    return list(
        db.scalars(
            select(TherapySession)
            .where(
                TherapySession.patient_id == session.patient_id,
                TherapySession.id != session.id,
                TherapySession.started_at.is_not(None),
                TherapySession.started_at <= session.started_at,
            )
            .order_by(TherapySession.started_at, TherapySession.id)
        )
    )


def earlier_outcomes(db: Session, session: TherapySession) -> list[SessionOutcome]:
    """Figures of the patient's earlier sessions that recorded steps, oldest first."""
    out = [session_outcome(db, s) for s in earlier_sessions(db, session)]
    return [o for o in out if o.steps > 0]


def _compare(value: float | None, before: Sequence[float | None]) -> dict[str, Any]:
    previous = _mean(before)
    change = None if value is None or previous is None else value - previous
    return {"value": value, "previous_mean": previous, "change": change}


def against_earlier(outcome: SessionOutcome, earlier: Sequence[SessionOutcome]) -> dict[str, Any]:
    """This session's figures beside the mean of the patient's earlier sessions."""
    out: dict[str, Any] = {
        "sessions": len(earlier),
        "session_ids": [o.session_id for o in earlier],
    }
    for name in ("steps", "cadence_steps_per_min", "distance_m", "assistance_pct", "effort_pct"):
        value = getattr(outcome, name)
        out[name] = _compare(
            None if value is None else float(value),
            [None if getattr(o, name) is None else float(getattr(o, name)) for o in earlier],
        )
    out["joints"] = {
        joint: {
            metric: _compare(
                getattr(j, metric),
                [getattr(o.joints[joint], metric) for o in earlier if joint in o.joints],
            )
            for metric in ("e_rms_deg", "effort_pct")
        }
        for joint, j in outcome.joints.items()
    }
    return out


# -- events and changes, grouped -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EventGroup:
    """Safety events of one kind at one joint: how many, when first and last, the worst value."""

    kind: str
    joint: str | None
    count: int
    first_t_s: float
    last_t_s: float
    worst_value: float | None
    limit: float | None
    message: str

    @property
    def words(self) -> str:
        return _words(self.kind)

    @property
    def sentence(self) -> str:
        """The kind's sentence at the worst value (:mod:`controller.runtime.alarms`)."""
        return event_sentence(
            self.kind, self.joint, self.worst_value, self.limit, self.message, format_number
        )

    @property
    def stops(self) -> bool:
        return self.kind in ROBOT_STOP_KINDS

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "words": self.words,
            "sentence": self.sentence,
            "joint": self.joint,
            "count": self.count,
            "first_t_s": self.first_t_s,
            "last_t_s": self.last_t_s,
            "worst_value": self.worst_value,
            "limit": self.limit,
            "stops": self.stops,
            "message": self.message,
        }


@dataclass(frozen=True, slots=True)
class UnassistedSpan:
    """A stretch of a session in which the robot gave no help, and what began it."""

    from_t_s: float
    to_t_s: float
    cause: str
    """The event kind that began it (a stop, ``estop``, ``paused``, ``link_loss``)."""
    joint: str | None = None
    message: str = ""
    value: float | None = None
    """The value and the limit of the event that began it (None: none)."""
    limit: float | None = None

    @property
    def seconds(self) -> float:
        return max(0.0, self.to_t_s - self.from_t_s)

    def as_dict(self) -> dict[str, Any]:
        return {
            "from_t_s": self.from_t_s,
            "to_t_s": self.to_t_s,
            "seconds": self.seconds,
            "cause": self.cause,
            "words": _words(self.cause),
            "sentence": event_sentence(
                self.cause, self.joint, self.value, self.limit, self.message, format_number
            ),
            "joint": self.joint,
            "message": self.message,
        }


def _words(kind: str) -> str:
    return EVENT_WORDS.get(kind, kind.replace("_", " "))


def _span(start: SafetyEvent, to_t_s: float) -> UnassistedSpan:
    """The stretch that ``start`` began, up to ``to_t_s``."""
    return UnassistedSpan(
        float(start.t_s),
        to_t_s,
        start.kind,
        start.joint,
        start.message,
        _finite(start.value),
        _finite(start.limit),
    )


def unassisted_spans(events: Sequence[SafetyEvent], end_t_s: float) -> list[UnassistedSpan]:
    """When the robot gave no help: from a stop, the e-stop, a pause or a lost link, to the
    next Resume (or the link's return, for a link loss), or to ``end_t_s``. A stop clears only
    with a Resume after its reset (the loop re-arms paused), so a reset alone does not end it."""
    spans: list[UnassistedSpan] = []
    open_from: SafetyEvent | None = None
    for e in sorted(events, key=lambda e: (e.t_s, e.id or 0)):
        if open_from is None and e.kind in UNASSISTED_FROM:
            open_from = e
        elif open_from is not None and (
            e.kind == "resumed" or (open_from.kind == "link_loss" and e.kind == "link_restored")
        ):
            spans.append(_span(open_from, float(e.t_s)))
            open_from = None
    if open_from is not None:
        end = max(float(end_t_s), float(open_from.t_s))
        spans.append(_span(open_from, end))
    return spans


def group_events(events: Sequence[SafetyEvent]) -> list[EventGroup]:
    """One group per (kind, joint), in the order each first happened (the quiet ones left
    out). The worst value is the one farthest beyond (or nearest to) the limit."""
    groups: dict[tuple[str, str | None], list[SafetyEvent]] = {}
    for e in sorted(events, key=lambda e: (e.t_s, e.id or 0)):
        if e.kind in CLEAR_KINDS:
            continue
        groups.setdefault((e.kind, e.joint), []).append(e)
    out = []
    for (kind, joint), items in groups.items():
        values = [e.value for e in items if e.value is not None and math.isfinite(e.value)]
        worst = max(values, key=abs) if values else None
        limits = [e.limit for e in items if e.limit is not None and math.isfinite(e.limit)]
        out.append(
            EventGroup(
                kind=kind,
                joint=joint,
                count=len(items),
                first_t_s=float(items[0].t_s),
                last_t_s=float(items[-1].t_s),
                worst_value=worst,
                limit=limits[0] if limits else None,
                message=items[0].message,
            )
        )
    return out


@dataclass(frozen=True, slots=True)
class ChangeGroup:
    """Consecutive changes of one parameter (a slider dragged): first old → last new value."""

    parameter: str
    first_t_s: float | None
    last_t_s: float | None
    old_value: Any
    new_value: Any
    count: int
    user: str | None
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameter": self.parameter,
            "first_t_s": self.first_t_s,
            "last_t_s": self.last_t_s,
            "old_value": self.old_value,
            "new_value": self.new_value,
            "count": self.count,
            "user": self.user,
            "reason": self.reason,
        }


def group_changes(
    changes: Sequence[ParameterChange], *, identifiable: bool = False
) -> list[ChangeGroup]:
    """Parameter changes without the no-ops (β 1 → 1), runs of one parameter less than
    :data:`GROUP_GAP_S` apart merged into one, and runs that end where they began dropped."""
    out: list[ChangeGroup] = []
    open_runs: dict[str, int] = {}
    for c in sorted(changes, key=lambda c: c.id or 0):
        user = c.user.username if identifiable and c.user else None
        index = open_runs.get(c.parameter)
        if index is not None:
            run = out[index]
            near = (
                c.t_s is None
                or run.last_t_s is None
                or abs(float(c.t_s) - float(run.last_t_s)) < GROUP_GAP_S
            )
            if near:
                out[index] = ChangeGroup(
                    c.parameter,
                    run.first_t_s,
                    c.t_s,
                    run.old_value,
                    c.new_value,
                    run.count + 1,
                    run.user,
                    run.reason,
                )
                continue
        open_runs[c.parameter] = len(out)
        out.append(
            ChangeGroup(c.parameter, c.t_s, c.t_s, c.old_value, c.new_value, 1, user, c.reason)
        )
    return [g for g in out if g.old_value != g.new_value]


# -- settings in words -----------------------------------------------------------------------


def _num(value: Any, digits: int = 3) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    if value == 0:
        return "0"
    if 1e3 <= abs(value) < 1e7:
        return f"{value:.0f}"
    if abs(value) >= 1e7 or abs(value) < 1e-2:
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}"


def settings_in_words(session: TherapySession) -> list[str]:
    """The session's settings as lines a therapist reads (no parameter names, units given)."""
    params = dict(session.controller_params or {})
    stored = dict(session.scenario or {})
    modes: dict[str, list[str]] = {"active": [], "passive": []}
    active = set(active_joints(session.exoskeleton_configuration))
    for joint in present_joints(session.exoskeleton_configuration):
        modes["active" if joint in active else "passive"].append(joint)
    lines = [
        f"Help: {controller_words(session.controller_kind)}.",
        "Exoskeleton: "
        + (", ".join(modes["active"]) or "no joint")
        + " driven"
        + (f"; {', '.join(modes['passive'])} free (measured only)" if modes["passive"] else "")
        + ".",
    ]
    if "alpha" in params and "beta" in params:
        lines.append(
            f"Guidance (α) {_num(params['alpha'])} per rad², effort (β) {_num(params['beta'])} "
            "per (N·m)²: more guidance holds the leg closer to the normal pattern, more "
            "effort leaves more of the work to the patient."
        )
    if session.controller_kind == "fixed" and "stiffness_nm_per_rad" in params:
        lines.append(f"Robot stiffness {_num(params['stiffness_nm_per_rad'])} N·m/rad.")
    if "stiffness_max_nm_per_rad" in params:
        lines.append(
            f"Robot stiffness at most {_num(params['stiffness_max_nm_per_rad'])} N·m/rad "
            "(100 % assistance)."
        )
    walk = []
    if stored.get("speed_kmh") is not None:
        walk.append(f"treadmill {_num(stored['speed_kmh'])} km/h")
    if stored.get("duration_s") is not None:
        walk.append(f"planned {_duration(float(stored['duration_s']))}")
    if session.preset:
        walk.append(f"patient model '{session.preset}'" if session.plant == "sim" else "")
    if stored.get("participation") == "passive":
        walk.append("patient passive")
    if walk := [w for w in walk if w]:
        lines.append("Walking: " + ", ".join(walk) + ".")
    link = stored.get("link_loss")
    if isinstance(link, dict) and link.get("policy"):
        what = {
            "ramp": f"help fades out over {_num(link.get('ramp_s', 0))} s",
            "hold": "help is kept",
            "stop": "the session stops",
        }.get(str(link["policy"]), str(link["policy"]))
        lines.append(f"If the dashboard is lost for {_num(link.get('timeout_s', 0))} s: {what}.")
    if session.plant == "sim":
        lines.append("Simulated session (no patient in the device).")
    return lines


def _duration(seconds: float | None) -> str:
    """``1 h 02 min``, ``4 min 05 s``, ``12 s``: how long, as a person says it."""
    if seconds is None or not math.isfinite(seconds):
        return MISSING
    s = round(seconds)
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


duration_words = _duration


def without_assistance(session: TherapySession, duration_s: float | None) -> dict[str, Any]:
    """How long the robot gave no help, each stretch with its cause (the report's line)."""
    end = duration_s if duration_s is not None and math.isfinite(duration_s) else 0.0
    spans = unassisted_spans(session.safety_events, end)
    return {
        "seconds": sum(s.seconds for s in spans),
        "of_seconds": end,
        "spans": [s.as_dict() for s in spans],
        "ended_stopped": bool(spans) and spans[-1].cause in STOP_KINDS and spans[-1].to_t_s >= end,
    }


def clinical_summary(db: Session, session_id: int) -> dict[str, Any]:
    """The end-of-session summary: figures, the same against the patient's earlier sessions,
    settings in words, safety events grouped, notes and sign-off.

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    outcome = session_outcome(db, session)
    earlier = earlier_outcomes(db, session)
    return {
        "session_id": session.id,
        "patient_id": session.patient_id,
        "patient_code": session.patient.code,
        "therapist": session.therapist.username if session.therapist else None,
        "state": session.state,
        "end_reason": session.end_reason,
        "outcome": outcome.as_dict(),
        "against_earlier": against_earlier(outcome, earlier),
        "settings": settings_in_words(session),
        "safety": [g.as_dict() for g in group_events(session.safety_events)],
        "without_assistance": without_assistance(session, outcome.duration_s),
        "notes": session.notes,
        "signed_off_by": session.signed_off_by,
        "signed_off_at": None
        if session.signed_off_at is None
        else session.signed_off_at.isoformat(),
    }
