"""The next session's settings from the patient's own stored sessions (the plan).

What it promises:

* **Assist as needed, across sessions.** The support (the cost weight β and the stiffness
  ceiling) follows what the patient lacks: the gap between the patient's estimated stiffness
  at the planned joint and the stiffness of an unimpaired joint in the same swing sub-phase
  (:data:`UNIMPAIRED_STIFFNESS_NM_PER_RAD`). The support target is the first planned
  session's settings scaled by ``gap_now / gap_first``, where ``gap_now`` is the least-squares
  trend of the last :data:`WINDOW` sessions evaluated at the last one (one noisy session does
  not move the plan; the reference does not drift as a chain of ratios would).
* **A stated step.** Nothing moves further from the last session than :data:`STEP_RULE`
  says; a change smaller than :data:`DEADBAND` of the value is not proposed (the setting is
  held). The rule travels with every plan (``step_rule``).
* **Bounded.** Every value is clipped to the limits it is given (the installation's stiffness
  ceiling, the clinical α/β ranges, the speed and duration ranges).
* **Said in a therapist's words.** Each setting has one sentence: what changed, by how much,
  and the trend it rests on.

The plan never changes the controller (a change of law is the therapist's decision); it keeps
α (only β/α shapes the optimum, so moving β alone is enough).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from controller.runtime.alarms import ROBOT_STOP_KINDS
from controller.system.patient import PRESETS
from sessions.models import Patient, TherapySession
from sessions.progress import active_joints, session_summary
from sessions.state import TERMINAL_STATES

WINDOW = 4
"""Sessions whose trend the plan reads (the last ones with estimates)."""

STEP_RULE: dict[str, str] = {
    "controller": "never changed by the plan",
    "alpha": "held (only the ratio beta/alpha shapes the optimum)",
    "beta": "at most x1.5 or /1.5 of the last session's",
    "stiffness_max_nm_per_rad": "at most 20 N m/rad from the last session's",
    "speed_kmh": "at most 0.1 km/h from the last session's",
    "duration_s": "at most 20 % from the last session's",
}
"""The largest step of each setting from the last session (stated in every plan)."""

BETA_FACTOR = 1.5
CEILING_STEP_NM_PER_RAD = 20.0
SPEED_STEP_KMH = 0.1
DURATION_STEP = 0.2
DEADBAND = 0.05
"""A relative change of a setting below this is not proposed: the setting is held."""
GAP_DEADBAND = 0.10
"""A change of the gap below this share of the reference gap (or below twice the sessions'
spread about their trend) is not a trend: the support is held."""
ERROR_DEADBAND = 0.05
"""Tracking counts as improving when its trend over the window fell by more than this share
(and by more than twice the sessions' spread about it)."""
GAP_FLOOR = 0.1
"""The smallest gap counted, as a share of the unimpaired stiffness (no division by zero when
the patient reaches it)."""

SUBPHASE_NAMES = ("early swing", "late swing")
DEFAULT_SPEED_KMH = 1.9
DEFAULT_DURATION_S = 300.0
"""The new-session form's defaults (what a patient's first plan proposes)."""


def _midpoints(joint: str) -> tuple[float, float]:
    ranges = PRESETS["healthy"][joint].stiffness_nm_per_rad
    return (sum(ranges[0]) / 2.0, sum(ranges[1]) / 2.0)


UNIMPAIRED_STIFFNESS_NM_PER_RAD: dict[str, tuple[float, float]] = {
    j: _midpoints(j) for j in ("hip", "knee", "ankle")
}
"""Per joint, the stiffness of an unimpaired joint in early and late swing (the middle of the
simulator's ``healthy`` ranges): the reference the gap is measured against."""


@dataclass(frozen=True, slots=True)
class PlanLimits:
    """What bounds a plan: the installation's and the clinic's ranges."""

    stiffness_max_nm_per_rad: float = 150.0
    alpha_range: tuple[float, float] = (1e2, 1e5)
    beta_range: tuple[float, float] = (0.1, 10.0)
    speed_range_kmh: tuple[float, float] = (0.5, 6.0)
    duration_range_s: tuple[float, float] = (30.0, 3600.0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "stiffness_max_nm_per_rad": self.stiffness_max_nm_per_rad,
            "alpha": list(self.alpha_range),
            "beta": list(self.beta_range),
            "speed_kmh": list(self.speed_range_kmh),
            "duration_s": list(self.duration_range_s),
        }


@dataclass(frozen=True, slots=True)
class SessionRecord:
    """What the plan reads of one stored session (means over its steps at the planned joint)."""

    session_id: int
    controller_kind: str
    params: Mapping[str, Any]
    speed_kmh: float
    duration_s: float
    patient_stiffness_nm_per_rad: tuple[float | None, float | None]
    """The estimate per swing sub-phase (early, late)."""
    robot_stiffness_nm_per_rad: float | None
    e_rms_deg: float | None
    stops: int
    """Safety events after which the robot gave no torque."""


@dataclass(frozen=True, slots=True)
class Proposal:
    """One setting: its proposed value, the last session's, and why."""

    value: Any
    last: Any
    reason: str
    trend: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "last": self.last, "reason": self.reason, "trend": self.trend}


@dataclass(frozen=True, slots=True)
class Plan:
    """The next session's settings, each with its reason."""

    joint: str
    based_on_session_id: int | None
    sessions_used: list[int]
    settings: dict[str, Proposal]
    limits: PlanLimits

    def values(self) -> dict[str, Any]:
        """The proposed settings alone (what a new session's form is filled with)."""
        return {k: p.value for k, p in self.settings.items()}

    def as_dict(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "based_on_session_id": self.based_on_session_id,
            "sessions_used": self.sessions_used,
            "settings": {k: p.as_dict() for k, p in self.settings.items()},
            "step_rule": dict(STEP_RULE),
            "limits": self.limits.as_dict(),
        }


def _clip(x: float, low: float, high: float) -> float:
    return float(min(max(x, low), high))


def _gap(joint: str, k: tuple[float | None, float | None]) -> float | None:
    """The mean gap to unimpaired over the sub-phases estimated (None: neither was)."""
    ref = UNIMPAIRED_STIFFNESS_NM_PER_RAD[joint]
    gaps = [max(r - v, GAP_FLOOR * r) for v, r in zip(k, ref, strict=True) if v is not None]
    return float(np.mean(gaps)) if gaps else None


def _trend_at_last(values: Sequence[float]) -> float:
    """The least-squares line through ``values`` (one per session), at the last session."""
    if len(values) < 3:
        return float(np.mean(values[-2:]))
    x = np.arange(len(values), dtype=float)
    slope, intercept = np.polyfit(x, np.asarray(values, float), 1)
    return float(slope * x[-1] + intercept)


def _moved_most(ks: Sequence[tuple[float | None, float | None]]) -> int:
    """The swing sub-phase (0 early, 1 late) whose estimate moved most over the window: the
    trend a therapist is told about."""
    moves = []
    for i in range(2):
        known: list[float] = [v for k in ks if (v := k[i]) is not None]
        moves.append(abs(known[-1] - known[0]) if len(known) >= 2 else -1.0)
    return int(np.argmax(moves))


def _noise(values: Sequence[float]) -> float:
    """The standard error of the trend's end point (the residual spread about the line);
    0 with fewer than 3 sessions."""
    if len(values) < 3:
        return 0.0
    x = np.arange(len(values), dtype=float)
    fit = np.polyval(np.polyfit(x, np.asarray(values, float), 1), x)
    resid = float(np.sqrt(np.sum((np.asarray(values) - fit) ** 2) / (len(values) - 2)))
    leverage = 1.0 / len(values) + (x[-1] - x.mean()) ** 2 / float(np.sum((x - x.mean()) ** 2))
    return resid * float(np.sqrt(leverage))


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.0f}"


def propose(
    history: Sequence[SessionRecord], joint: str = "knee", limits: PlanLimits | None = None
) -> Plan:
    """The next session's settings from ``history`` (oldest first).

    With no session to read, the plan is the product's defaults, said so.
    """
    limits = limits or PlanLimits()
    usable = [r for r in history if r.patient_stiffness_nm_per_rad != (None, None)]
    if not history:
        return Plan(joint, None, [], _first_plan(limits), limits)
    last = history[-1]
    window = usable[-WINDOW:]
    first = next((r for r in usable if "beta" in r.params), None)
    settings: dict[str, Proposal] = {
        "controller": Proposal(
            last.controller_kind,
            last.controller_kind,
            f"{last.controller_kind} kept: the plan does not change the controller.",
        )
    }
    trend: dict[str, Any] = {}
    scale = 1.0
    if window and first is not None and last in usable:
        values = [
            g for r in window if (g := _gap(joint, r.patient_stiffness_nm_per_rad)) is not None
        ]
        ref = UNIMPAIRED_STIFFNESS_NM_PER_RAD[joint]
        floor = GAP_FLOOR * float(np.mean(ref))
        gap_now = max(_trend_at_last(values), floor)
        # the reference: every session that ran with the first session's support
        same = [
            g
            for r in usable
            if r.params.get("beta") == first.params.get("beta")
            and r.params.get("stiffness_max_nm_per_rad")
            == first.params.get("stiffness_max_nm_per_rad")
            and (g := _gap(joint, r.patient_stiffness_nm_per_rad)) is not None
        ][:WINDOW]
        gap_first = float(np.mean(same)) if same else (values[0] if values else 1.0)
        noise = _noise(values)
        if abs(gap_now - gap_first) > max(GAP_DEADBAND * gap_first, 2.0 * noise):
            scale = gap_now / max(gap_first, floor)
        sub = _moved_most([r.patient_stiffness_nm_per_rad for r in window])
        ks = [r.patient_stiffness_nm_per_rad[sub] for r in window]
        trend = {
            "metric": f"patient_stiffness_nm_per_rad ({SUBPHASE_NAMES[sub]})",
            "joint": joint,
            "sessions": [r.session_id for r in window],
            "values": [None if k is None else round(k, 1) for k in ks],
            "unimpaired": ref[sub],
            "gap_now_nm_per_rad": round(gap_now, 1),
            "gap_first_nm_per_rad": round(gap_first, 1),
            "gap_noise_nm_per_rad": round(noise, 1),
            "support_scale": round(scale, 3),
        }
    settings["alpha"] = _alpha(last, limits)
    settings["beta"] = _beta(last, first, scale, trend, joint, limits)
    settings["stiffness_max_nm_per_rad"] = _ceiling(last, first, scale, trend, joint, limits)
    settings["speed_kmh"] = _speed(last, window, limits)
    settings["duration_s"] = _duration(last, window, limits)
    return Plan(joint, last.session_id, [r.session_id for r in window], settings, limits)


def _first_plan(limits: PlanLimits) -> dict[str, Proposal]:
    why = "no earlier session of this patient: the product's default."
    return {
        "controller": Proposal("mpc", None, why),
        "alpha": Proposal(None, None, "the controller's default: " + why),
        "beta": Proposal(None, None, "the controller's default: " + why),
        "stiffness_max_nm_per_rad": Proposal(
            limits.stiffness_max_nm_per_rad, None, "the installation's ceiling: " + why
        ),
        "speed_kmh": Proposal(DEFAULT_SPEED_KMH, None, why),
        "duration_s": Proposal(DEFAULT_DURATION_S, None, why),
    }


def _trend_sentence(trend: Mapping[str, Any], joint: str) -> str:
    values = [v for v in trend.get("values", []) if v is not None]
    if not values:
        return "no estimate of the patient's stiffness"
    sub = str(trend["metric"]).split("(")[-1].rstrip(")")
    n = len(trend["sessions"])
    way = "rose" if values[-1] > values[0] else "fell" if values[-1] < values[0] else "held"
    return (
        f"{joint} stiffness in {sub} {way} from {values[0]:.0f} to {values[-1]:.0f} N·m/rad "
        f"over the last {n} session{'s' if n != 1 else ''} (unimpaired about "
        f"{trend['unimpaired']:.0f})"
    )


def _why_held(scale: float) -> str:
    return (
        "the change is within the sessions' own spread"
        if scale == 1.0
        else "the support already matches what the patient lacks"
    )


def _alpha(last: SessionRecord, limits: PlanLimits) -> Proposal:
    alpha = last.params.get("alpha")
    if alpha is None:
        return Proposal(None, None, f"{last.controller_kind} has no tracking weight.")
    value = _clip(float(alpha), *limits.alpha_range)
    return Proposal(
        value, alpha, f"tracking weight α kept at {_fmt(value)}: β alone sets the balance."
    )


def _beta(
    last: SessionRecord,
    first: SessionRecord | None,
    scale: float,
    trend: Mapping[str, Any],
    joint: str,
    limits: PlanLimits,
) -> Proposal:
    beta = last.params.get("beta")
    if beta is None or first is None:
        return Proposal(None, beta, f"{last.controller_kind} has no effort weight.")
    beta = float(beta)
    target = float(first.params["beta"]) / max(scale, 1e-6)
    value = _clip(target, beta / BETA_FACTOR, beta * BETA_FACTOR)
    if abs(value - beta) <= DEADBAND * beta:
        value = beta
    value = _clip(value, *limits.beta_range)  # a limit wins over the step
    why = _trend_sentence(trend, joint)
    if value > beta:
        say = f"raise the effort weight β from {_fmt(beta)} to {_fmt(value)} (less help)"
    elif value < beta:
        say = f"lower the effort weight β from {_fmt(beta)} to {_fmt(value)} (more help)"
    else:
        say = f"keep the effort weight β at {_fmt(beta)} ({_why_held(scale)})"
    return Proposal(value, beta, f"{why}: {say}.", dict(trend))


def _ceiling(
    last: SessionRecord,
    first: SessionRecord | None,
    scale: float,
    trend: Mapping[str, Any],
    joint: str,
    limits: PlanLimits,
) -> Proposal:
    ceiling = last.params.get("stiffness_max_nm_per_rad")
    if ceiling is None or first is None:
        return Proposal(None, ceiling, f"{last.controller_kind} has no stiffness ceiling.")
    ceiling = float(ceiling)
    target = float(first.params.get("stiffness_max_nm_per_rad", ceiling)) * scale
    value = _clip(target, ceiling - CEILING_STEP_NM_PER_RAD, ceiling + CEILING_STEP_NM_PER_RAD)
    if abs(value - ceiling) <= DEADBAND * ceiling:
        value = ceiling
    value = _clip(round(value, 1), 5.0, limits.stiffness_max_nm_per_rad)  # a limit wins
    why = _trend_sentence(trend, joint)
    verb = "raise" if value > ceiling else "lower" if value < ceiling else "keep"
    to = (
        f"from {_fmt(ceiling)} to {_fmt(value)} N·m/rad"
        if value != ceiling
        else f"at {_fmt(value)} N·m/rad ({_why_held(scale)})"
    )
    bound = ""
    if value >= limits.stiffness_max_nm_per_rad and target > value:
        bound = f" (the installation's limit is {_fmt(limits.stiffness_max_nm_per_rad)})"
    return Proposal(value, ceiling, f"{why}: {verb} the support ceiling {to}{bound}.", dict(trend))


def _improving(window: Sequence[SessionRecord]) -> tuple[bool, list[float]]:
    """Whether the tracking error's trend over the window fell by more than the deadband."""
    errors = [r.e_rms_deg for r in window if r.e_rms_deg is not None]
    if len(errors) < 3:
        return False, errors
    x = np.arange(len(errors), dtype=float)
    slope = float(np.polyfit(x, np.asarray(errors), 1)[0])
    drop = -slope * (len(errors) - 1)
    return drop > max(ERROR_DEADBAND * float(np.mean(errors)), 2.0 * _noise(errors)), errors


def _speed(last: SessionRecord, window: Sequence[SessionRecord], limits: PlanLimits) -> Proposal:
    improving, errors = _improving(window)
    trend = {"metric": "e_rms_deg", "values": [round(e, 2) for e in errors], "stops": last.stops}
    if last.stops:
        value = last.speed_kmh - SPEED_STEP_KMH
        why = f"{last.stops} safety stop(s) in the last session: slow down"
    elif improving:
        value = last.speed_kmh + SPEED_STEP_KMH
        why = f"tracking error fell from {errors[0]:.1f}° to {errors[-1]:.1f}° with no safety stop: walk a little faster"
    else:
        value = last.speed_kmh
        why = "tracking error did not fall: keep the speed"
    value = round(_clip(value, *limits.speed_range_kmh), 2)
    return Proposal(
        value, last.speed_kmh, f"{why} ({_fmt(last.speed_kmh)} → {value:g} km/h).", trend
    )


def _duration(last: SessionRecord, window: Sequence[SessionRecord], limits: PlanLimits) -> Proposal:
    improving, errors = _improving(window)
    trend = {"metric": "e_rms_deg", "values": [round(e, 2) for e in errors], "stops": last.stops}
    if last.stops:
        value, why = (
            last.duration_s * (1 - DURATION_STEP),
            "a safety stop last time: a shorter session",
        )
    elif improving:
        value, why = (
            last.duration_s * (1 + DURATION_STEP),
            "tracking improving with no safety stop: a longer session",
        )
    else:
        value, why = last.duration_s, "keep the session's length"
    value = round(_clip(value, *limits.duration_range_s), 0)
    return Proposal(
        value, last.duration_s, f"{why} ({last.duration_s:.0f} → {value:.0f} s).", trend
    )


# -- from the store ------------------------------------------------------------------------


def _speed_of(session: TherapySession) -> float:
    scenario = session.scenario or {}
    raw = scenario.get("raw") or {}
    return float(
        scenario.get("speed_kmh") or (raw.get("gait") or {}).get("speed_kmh") or DEFAULT_SPEED_KMH
    )


def _duration_of(session: TherapySession) -> float:
    """The session's planned length (a session made through the API stores it; a simulated
    one, counted in steps, gets the form's default)."""
    scenario = session.scenario or {}
    return float(scenario.get("duration_s") or DEFAULT_DURATION_S)


def session_record(db: Session, session: TherapySession, joint: str) -> SessionRecord:
    """What the plan reads of one stored session."""
    from sessions.repository import effective_parameters

    summary = session_summary(db, session.id).joints.get(joint)
    stops = sum(1 for e in session.safety_events if e.kind in ROBOT_STOP_KINDS)
    return SessionRecord(
        session_id=session.id,
        controller_kind=session.controller_kind,
        params=effective_parameters(session.controller_kind, session.controller_params),
        speed_kmh=_speed_of(session),
        duration_s=_duration_of(session),
        patient_stiffness_nm_per_rad=(None, None)
        if summary is None
        else summary.patient_stiffness_by_subphase_nm_per_rad,
        robot_stiffness_nm_per_rad=None if summary is None else summary.robot_stiffness_nm_per_rad,
        e_rms_deg=None if summary is None else summary.e_rms_deg,
        stops=stops,
    )


def plan_for_patient(db: Session, patient: Patient, limits: PlanLimits | None = None) -> Plan:
    """The plan from every finished session of ``patient`` (completed or stopped, with steps)."""
    done = [s for s in patient.sessions if s.state in TERMINAL_STATES]
    joint = "knee"
    if done:
        active = active_joints(done[-1].exoskeleton_configuration)
        joint = "knee" if "knee" in active else (active[0] if active else "knee")
    history = [session_record(db, s, joint) for s in done]
    history = [h for h in history if h.e_rms_deg is not None]
    return propose(history, joint, limits)
