"""Per-step metrics, per swing sub-phase and joint, from the signals of one step.

The same function serves a simulated session (the simulator's true signals) and a live one
(the telemetry frames the recorder received), so both store comparable numbers:

* ``e_rms_deg``, ``tau_user_rms_nm``, ``tau_robot_rms_nm``: RMS over the sub-phase's ticks
  (seed 002 eqs. 5.1-5.3 restricted to the sub-phase; :func:`combine_rms` recovers the whole
  swing phase exactly). ``samples`` counts the ticks whose measurement arrived; a tick
  without a measurement (a live loop's missing sample) is left out of every RMS, and a
  torque value missing on a tick (the estimator's first tick of a step) out of its own;
* robot stiffness and damping: means over the sub-phase;
* patient stiffness and damping: given (an estimator's or the simulator's draw) or None.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.model.conventions import JOINTS
from controller.runtime.telemetry import PACKED_COLUMNS
from controller.sim.metrics import rms_per_step

SUBPHASES = (1, 2)

METRIC_FIELDS = (
    "samples",
    "t_start_s",
    "e_rms_deg",
    "tau_user_rms_nm",
    "tau_robot_rms_nm",
    "robot_stiffness_nm_per_rad",
    "robot_damping_nms_per_rad",
    "patient_stiffness_nm_per_rad",
    "patient_damping_nms_per_rad",
)
"""The value columns of a ``step_metrics`` row (its key is step, sub-phase and joint)."""


def _value(x: float) -> float | None:
    """A float for the database, ``None`` for NaN (nothing was measured)."""
    return None if math.isnan(x) else float(x)


def _rms(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """RMS over the ticks of (ticks, 3): the core's per-step RMS of a single step."""
    return rms_per_step(x[np.newaxis])[0]


def _finite_rms(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """RMS over the ticks with a value, per joint; NaN where a joint has none.

    A live loop has ticks without a value: a measurement that did not arrive (the safety
    supervisor tolerates a few), the estimator's first tick of a step. They are left out
    rather than making the whole sub-phase unknown.
    """
    finite = np.isfinite(x)
    n = finite.sum(axis=0)
    total = np.where(finite, x * x, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(total / np.maximum(n, 1)), np.nan)


def subphase_metrics(
    *,
    step: int,
    t_s: ArrayLike,
    subphase: ArrayLike,
    q_desired_rad: ArrayLike,
    q_rad: ArrayLike,
    tau_user_nm: ArrayLike | None,
    tau_robot_nm: ArrayLike,
    robot_stiffness_nm_per_rad: ArrayLike,
    robot_damping_nms_per_rad: ArrayLike | None = None,
    patient_stiffness_nm_per_rad: ArrayLike | None = None,
    patient_damping_nms_per_rad: ArrayLike | None = None,
) -> list[dict[str, Any]]:
    """The ``step_metrics`` rows (without ``session_id``) of one step.

    Args:
        step: step index.
        t_s: (ticks,) session time, s.
        subphase: (ticks,) swing sub-phase of each tick, 1 or 2.
        q_desired_rad, q_rad, tau_user_nm, tau_robot_nm: (ticks, 3), model convention; a
            ``tau_user_nm`` that is None or NaN stores NULL (no estimate).
        robot_stiffness_nm_per_rad, robot_damping_nms_per_rad: (ticks, 3).
        patient_stiffness_nm_per_rad, patient_damping_nms_per_rad: (3, 2) per joint and
            sub-phase, or None.
    """
    t = np.asarray(t_s, dtype=float)
    sub = np.asarray(subphase).astype(int)
    e = np.rad2deg(np.asarray(q_desired_rad, dtype=float) - np.asarray(q_rad, dtype=float))
    nan = np.full(e.shape, np.nan)
    tau_u = nan if tau_user_nm is None else np.asarray(tau_user_nm, dtype=float)
    tau_r = np.asarray(tau_robot_nm, dtype=float)
    k_r = np.asarray(robot_stiffness_nm_per_rad, dtype=float)
    b_r = (
        nan
        if robot_damping_nms_per_rad is None
        else np.asarray(robot_damping_nms_per_rad, dtype=float)
    )
    k_p = (
        np.full((3, 2), np.nan)
        if patient_stiffness_nm_per_rad is None
        else np.asarray(patient_stiffness_nm_per_rad, dtype=float)
    )
    b_p = (
        np.full((3, 2), np.nan)
        if patient_damping_nms_per_rad is None
        else np.asarray(patient_damping_nms_per_rad, dtype=float)
    )
    rows: list[dict[str, Any]] = []
    measured = np.all(np.isfinite(e) & np.isfinite(tau_r), axis=1)  # the measurement arrived
    for s in SUBPHASES:
        mask = (sub == s) & measured
        n = int(mask.sum())
        if n == 0:  # nothing measured in this sub-phase: no row rather than a made-up one
            continue
        e_rms, tu_rms, tr_rms = _rms(e[mask]), _finite_rms(tau_u[mask]), _rms(tau_r[mask])
        k_mean, b_mean = k_r[mask].mean(axis=0), b_r[mask].mean(axis=0)
        for i, joint in enumerate(JOINTS):
            rows.append(
                {
                    "step": int(step),
                    "subphase": s,
                    "joint": joint,
                    "samples": n,
                    "t_start_s": float(t[mask][0]),
                    "e_rms_deg": float(e_rms[i]),
                    "tau_user_rms_nm": _value(tu_rms[i]),
                    "tau_robot_rms_nm": float(tr_rms[i]),
                    "robot_stiffness_nm_per_rad": float(k_mean[i]),
                    "robot_damping_nms_per_rad": _value(b_mean[i]),
                    "patient_stiffness_nm_per_rad": _value(k_p[i, s - 1]),
                    "patient_damping_nms_per_rad": _value(b_p[i, s - 1]),
                }
            )
    return rows


_COL = {name: i for i, name in enumerate(PACKED_COLUMNS)}


def _joint_columns(rows: NDArray[np.floating], field: str) -> NDArray[np.float64]:
    return np.asarray(rows[:, [_COL[f"{field}[{j}]"] for j in JOINTS]], dtype=float)


def metrics_from_packed(
    rows: NDArray[np.floating],
    patient_stiffness_nm_per_rad: ArrayLike | None = None,
    patient_damping_nms_per_rad: ArrayLike | None = None,
) -> list[dict[str, Any]]:
    """:func:`subphase_metrics` of one step's packed telemetry frames (frames × columns).

    The patient's torque is the frames' estimate (NULL where no estimator ran).
    """
    return subphase_metrics(
        step=int(rows[0, _COL["step"]]),
        t_s=rows[:, _COL["t_s"]],
        subphase=rows[:, _COL["subphase"]],
        q_desired_rad=_joint_columns(rows, "q_desired_rad"),
        q_rad=_joint_columns(rows, "q_rad"),
        tau_user_nm=_joint_columns(rows, "tau_user_estimate_nm"),
        tau_robot_nm=_joint_columns(rows, "tau_robot_nm"),
        robot_stiffness_nm_per_rad=_joint_columns(rows, "robot_stiffness_nm_per_rad"),
        robot_damping_nms_per_rad=_joint_columns(rows, "robot_damping_nms_per_rad"),
        patient_stiffness_nm_per_rad=patient_stiffness_nm_per_rad,
        patient_damping_nms_per_rad=patient_damping_nms_per_rad,
    )


def combine_rms(samples: ArrayLike, rms: ArrayLike) -> float:
    """The RMS over the union of parts with ``samples`` ticks and RMS ``rms`` each.

    NaN when any part has no value (a torque nobody estimated).
    """
    n = np.asarray(samples, dtype=float)
    r = np.asarray(rms, dtype=float)
    return float(np.sqrt(np.sum(n * r * r) / np.sum(n)))
