"""Progress: what the per-step metrics say per session, per joint, and across sessions.

* :func:`step_series`: one value per step and joint (the whole swing phase: RMS recombined
  from the two sub-phases, robot gains weighted by their ticks), plus the patient's impedance
  per sub-phase;
* :func:`session_summary`: their means over the session's steps, per joint;
* :func:`patient_progress`: every session of a patient in time order, the trend of each mean
  (least-squares slope per week of session start time) and the last session against the one
  before it.

A session counts once it has metrics; joints are those the session's exoskeleton has.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.control.names import clinical_name
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import CONFIGURATIONS, JointMode
from sessions.models import Patient, StepMetric, TherapySession
from sessions.repository import get_session
from sessions.stepmetrics import METRIC_FIELDS

SECONDS_PER_WEEK = 7 * 24 * 3600.0

TREND_METRICS = (
    "e_rms_deg",
    "tau_user_rms_nm",
    "tau_robot_rms_nm",
    "robot_stiffness_nm_per_rad",
    "patient_stiffness_nm_per_rad",
)
"""The per-joint means whose trend and last-vs-previous change are reported."""


def present_joints(configuration: str) -> tuple[str, ...]:
    """The joints an exoskeleton configuration has (all three for a custom mix)."""
    modes = CONFIGURATIONS.get(configuration)
    if modes is None:
        return JOINTS
    return tuple(j for j, m in zip(JOINTS, modes, strict=True) if m is not JointMode.ABSENT)


def active_joints(configuration: str) -> tuple[str, ...]:
    """The joints an exoskeleton configuration actuates (all three for a custom mix)."""
    modes = CONFIGURATIONS.get(configuration)
    if modes is None:
        return JOINTS
    return tuple(j for j, m in zip(JOINTS, modes, strict=True) if m is JointMode.ACTIVE)


@dataclass(frozen=True, slots=True)
class JointSeries:
    """One joint, one value per step (arrays of length ``steps``). NaN: not measured."""

    step: NDArray[np.int64]
    t_start_s: NDArray[np.float64]
    e_rms_deg: NDArray[np.float64]
    tau_user_rms_nm: NDArray[np.float64]
    tau_robot_rms_nm: NDArray[np.float64]
    robot_stiffness_nm_per_rad: NDArray[np.float64]
    robot_damping_nms_per_rad: NDArray[np.float64]
    patient_stiffness_nm_per_rad: NDArray[np.float64]  # (steps, 2): sub-phases 1, 2
    patient_damping_nms_per_rad: NDArray[np.float64]  # (steps, 2)


_FIELDS = METRIC_FIELDS


def _whole_swing(grid: NDArray[np.float64], name: str, *, rms: bool) -> NDArray[np.float64]:
    """Per step, the two sub-phases' values of ``name`` recombined by their tick counts.

    ``grid`` is (steps, sub-phase, field). An RMS recombines as ``sqrt(Σ n·rms² / Σ n)``, a
    mean as ``Σ n·mean / Σ n``; a missing value in a sub-phase that has ticks gives NaN.
    """
    samples = np.nan_to_num(grid[..., _FIELDS.index("samples")])
    v = grid[..., _FIELDS.index(name)]
    part = np.where(samples > 0, samples * (v * v if rms else v), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = part.sum(axis=1) / samples.sum(axis=1)
    return np.sqrt(out) if rms else out


def step_series(db: Session, session_id: int) -> dict[str, JointSeries]:
    """Per joint, the per-step values of a session (see the module docstring).

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    rows = db.execute(
        select(
            StepMetric.step,
            StepMetric.subphase,
            StepMetric.joint,
            *(getattr(StepMetric, f) for f in _FIELDS),
        )
        .where(StepMetric.session_id == session_id)
        .order_by(StepMetric.step, StepMetric.subphase)
    ).all()
    out: dict[str, JointSeries] = {}
    for joint in present_joints(session.exoskeleton_configuration):
        mine = [r for r in rows if r.joint == joint]
        steps = np.array(sorted({r.step for r in mine}), dtype=np.int64)
        index = {int(s): i for i, s in enumerate(steps)}
        n = len(steps)
        # (steps, sub-phase, field); NaN where a sub-phase or a value is missing
        grid = np.full((n, 2, len(_FIELDS)), np.nan)
        for r in mine:
            grid[index[r.step], r.subphase - 1] = [
                np.nan if getattr(r, f) is None else getattr(r, f) for f in _FIELDS
            ]
        out[joint] = JointSeries(
            step=steps,
            t_start_s=np.nanmin(grid[..., _FIELDS.index("t_start_s")], axis=1)
            if n
            else np.zeros(0),
            e_rms_deg=_whole_swing(grid, "e_rms_deg", rms=True),
            tau_user_rms_nm=_whole_swing(grid, "tau_user_rms_nm", rms=True),
            tau_robot_rms_nm=_whole_swing(grid, "tau_robot_rms_nm", rms=True),
            robot_stiffness_nm_per_rad=_whole_swing(grid, "robot_stiffness_nm_per_rad", rms=False),
            robot_damping_nms_per_rad=_whole_swing(grid, "robot_damping_nms_per_rad", rms=False),
            patient_stiffness_nm_per_rad=grid[..., _FIELDS.index("patient_stiffness_nm_per_rad")],
            patient_damping_nms_per_rad=grid[..., _FIELDS.index("patient_damping_nms_per_rad")],
        )
    return out


def _mean(x: NDArray[np.float64]) -> float | None:
    """Mean over the finite values; None when there are none."""
    finite = x[np.isfinite(x)]
    return float(finite.mean()) if finite.size else None


def effort_share_pct(tau_user_rms: float | None, tau_robot_rms: float | None) -> float | None:
    """The patient's share of the joint torque, %; None where either is unknown or both 0."""
    if tau_user_rms is None or tau_robot_rms is None:
        return None
    total = abs(tau_user_rms) + abs(tau_robot_rms)
    return None if total <= 0.0 else 100.0 * abs(tau_user_rms) / total


@dataclass(frozen=True, slots=True)
class JointSummary:
    """One joint over a session: the means of its per-step values (per-step RMS averaged
    over the steps, as the control core's metrics and the seed's tables do,
    :func:`controller.sim.metrics.joint_metrics`). None: nothing measured it. The Progress view, the comparison of two
    sessions, the summary and the report all read a session's figures from here
    (:func:`summarize_series`), so they cannot disagree."""

    steps: int
    e_rms_deg: float | None
    tau_user_rms_nm: float | None
    tau_robot_rms_nm: float | None
    robot_stiffness_nm_per_rad: float | None
    robot_damping_nms_per_rad: float | None
    patient_stiffness_nm_per_rad: float | None  # mean of both sub-phases
    patient_stiffness_by_subphase_nm_per_rad: tuple[float | None, float | None]
    patient_damping_by_subphase_nms_per_rad: tuple[float | None, float | None]

    @property
    def effort_pct(self) -> float | None:
        """The patient's share of the joint torque (:func:`effort_share_pct`), %."""
        return effort_share_pct(self.tau_user_rms_nm, self.tau_robot_rms_nm)

    def as_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "effort_pct": self.effort_pct,
            "e_rms_deg": self.e_rms_deg,
            "tau_user_rms_nm": self.tau_user_rms_nm,
            "tau_robot_rms_nm": self.tau_robot_rms_nm,
            "robot_stiffness_nm_per_rad": self.robot_stiffness_nm_per_rad,
            "robot_damping_nms_per_rad": self.robot_damping_nms_per_rad,
            "patient_stiffness_nm_per_rad": self.patient_stiffness_nm_per_rad,
            "patient_stiffness_by_subphase_nm_per_rad": list(
                self.patient_stiffness_by_subphase_nm_per_rad
            ),
            "patient_damping_by_subphase_nms_per_rad": list(
                self.patient_damping_by_subphase_nms_per_rad
            ),
        }


def summarize_series(series: JointSeries) -> JointSummary:
    """One joint's session figures from its per-step values (the one function every view
    of a session's figures uses)."""
    k_p, b_p = series.patient_stiffness_nm_per_rad, series.patient_damping_nms_per_rad
    return JointSummary(
        steps=len(series.step),
        e_rms_deg=_mean(series.e_rms_deg),
        tau_user_rms_nm=_mean(series.tau_user_rms_nm),
        tau_robot_rms_nm=_mean(series.tau_robot_rms_nm),
        robot_stiffness_nm_per_rad=_mean(series.robot_stiffness_nm_per_rad),
        robot_damping_nms_per_rad=_mean(series.robot_damping_nms_per_rad),
        patient_stiffness_nm_per_rad=_mean(k_p.reshape(-1)),
        patient_stiffness_by_subphase_nm_per_rad=(_mean(k_p[:, 0]), _mean(k_p[:, 1])),
        patient_damping_by_subphase_nms_per_rad=(_mean(b_p[:, 0]), _mean(b_p[:, 1])),
    )


@dataclass(frozen=True, slots=True)
class SessionSummary:
    """One session's per-joint means."""

    session_id: int
    state: str
    started_at: datetime | None
    exoskeleton_configuration: str
    controller_kind: str
    joints: dict[str, JointSummary]

    @property
    def steps(self) -> int:
        return max((j.steps for j in self.joints.values()), default=0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "state": self.state,
            "started_at": None if self.started_at is None else self.started_at.isoformat(),
            "exoskeleton_configuration": self.exoskeleton_configuration,
            "controller_kind": self.controller_kind,
            "controller_name": clinical_name(self.controller_kind),
            "steps": self.steps,
            "joints": {j: s.as_dict() for j, s in self.joints.items()},
        }


def session_summary(db: Session, session_id: int) -> SessionSummary:
    """Per joint, the means over the session's steps.

    Raises:
        NotFoundError: no such session.
    """
    session = get_session(db, session_id)
    series = step_series(db, session_id)
    return SessionSummary(
        session_id=session.id,
        state=session.state,
        started_at=session.started_at,
        exoskeleton_configuration=session.exoskeleton_configuration,
        controller_kind=session.controller_kind,
        joints={j: summarize_series(s) for j, s in series.items()},
    )


@dataclass(frozen=True, slots=True)
class Change:
    """One metric of one joint, last session against the previous one."""

    last: float
    previous: float

    @property
    def change(self) -> float:
        return self.last - self.previous

    @property
    def relative_change(self) -> float | None:
        return None if self.previous == 0.0 else self.change / abs(self.previous)

    def as_dict(self) -> dict[str, float | None]:
        return {
            "last": self.last,
            "previous": self.previous,
            "change": self.change,
            "relative_change": self.relative_change,
        }


@dataclass(frozen=True, slots=True)
class PatientProgress:
    """A patient's sessions in time order, trends per week and last-vs-previous changes."""

    patient_code: str
    sessions: list[SessionSummary]
    trend_per_week: dict[str, dict[str, float | None]] = field(default_factory=dict)
    last_vs_previous: dict[str, dict[str, Change]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "patient": self.patient_code,
            "sessions": [s.as_dict() for s in self.sessions],
            "trend_per_week": self.trend_per_week,
            "last_vs_previous": {
                "last_session_id": self.sessions[-1].session_id if len(self.sessions) > 1 else None,
                "previous_session_id": self.sessions[-2].session_id
                if len(self.sessions) > 1
                else None,
                "joints": {
                    j: {m: c.as_dict() for m, c in metrics.items()}
                    for j, metrics in self.last_vs_previous.items()
                },
            },
        }


def _metric(summary: SessionSummary, joint: str, metric: str) -> float | None:
    j = summary.joints.get(joint)
    return None if j is None else getattr(j, metric)


MIN_TREND_SPAN_S = 24 * 3600.0
"""Sessions must span at least a day for a trend per week to mean anything."""


def slope_per_week(times: list[datetime], values: list[float]) -> float | None:
    """Least-squares slope of ``values`` against ``times``, per week.

    None for fewer than two sessions or sessions all within :data:`MIN_TREND_SPAN_S` (two
    sessions an hour apart would give a "trend" of thousands per week).
    """
    if len(values) < 2 or (max(times) - min(times)).total_seconds() < MIN_TREND_SPAN_S:
        return None
    t0 = min(times)
    weeks = np.array([(t - t0).total_seconds() / SECONDS_PER_WEEK for t in times])
    return float(np.polyfit(weeks, np.asarray(values, dtype=float), 1)[0])


def patient_progress(db: Session, patient: Patient) -> PatientProgress:
    """Every session of ``patient`` that has metrics, with trends and the last change."""
    ids = db.scalars(
        select(TherapySession.id)
        .where(TherapySession.patient_id == patient.id)
        .order_by(TherapySession.started_at, TherapySession.id)
    ).all()
    sessions = [s for s in (session_summary(db, i) for i in ids) if s.steps > 0]
    joints = [j for j in JOINTS if any(j in s.joints for s in sessions)]
    trend: dict[str, dict[str, float | None]] = {}
    for joint in joints:
        trend[joint] = {}
        for metric in TREND_METRICS:
            points = [
                (s.started_at, v)
                for s in sessions
                if s.started_at is not None and (v := _metric(s, joint, metric)) is not None
            ]
            trend[joint][metric] = slope_per_week([p[0] for p in points], [p[1] for p in points])
    changes: dict[str, dict[str, Change]] = {}
    if len(sessions) >= 2:
        last, previous = sessions[-1], sessions[-2]
        for joint in joints:
            pairs = {
                m: (_metric(last, joint, m), _metric(previous, joint, m)) for m in TREND_METRICS
            }
            changes[joint] = {
                m: Change(a, b) for m, (a, b) in pairs.items() if a is not None and b is not None
            }
    return PatientProgress(patient.code, sessions, trend, changes)
