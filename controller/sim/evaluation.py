"""Estimators evaluated on a simulated run: the JSON objects of ``exotutor estimate --json``
(the estimate against the impedance the simulator drew) and of the ``estimates`` key that
``exotutor simulate --json`` gains (both per joint the exoskeleton has and per sub-phase).

Only a simulation knows the patient's true impedance, so this lives with the simulator, not
with the estimators."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.estimation.impedance_ls import (
    ImpedanceEstimate,
    estimate_impedance,
    torque_rms_error_nm,
)
from controller.estimation.registry import DEFAULT_ESTIMATOR
from controller.model.conventions import JOINTS
from controller.system.result import SimulationResult


def _number(x: float) -> float | None:
    """JSON has no NaN: a sub-phase without an estimate is ``null``."""
    return None if not math.isfinite(x) else float(x)


def _phases(
    estimate: ImpedanceEstimate, joint: int, truth: SimulationResult | None
) -> dict[str, dict[str, float | None]]:
    k_est = estimate.mean_stiffness_nm_per_rad[joint]
    b_est = estimate.mean_damping_nms_per_rad[joint]
    out: dict[str, dict[str, float | None]] = {}
    for p in range(2):
        row: dict[str, float | None] = {}
        if truth is not None:
            row["stiffness_true"] = float(truth.patient_stiffness_nm_per_rad[:, joint, p].mean())
        row["stiffness_est"] = _number(k_est[p])
        if truth is not None:
            row["damping_true"] = float(truth.patient_damping_nms_per_rad[:, joint, p].mean())
        row["damping_est"] = _number(b_est[p])
        out[f"phase{p + 1}"] = row
    return out


def _present(result: SimulationResult) -> list[tuple[int, str]]:
    present = result.setup.exoskeleton.present_joints
    return [(i, j) for i, j in enumerate(JOINTS) if j in present]


def estimation_report(result: SimulationResult, estimate: ImpedanceEstimate) -> dict[str, Any]:
    """``exotutor estimate --json``: true (means of what the simulator drew) and estimated
    (means of the per-step fits) stiffness and damping per joint and sub-phase, and the RMS
    error of the estimated patient torque per joint."""
    rms: NDArray[np.float64] = torque_rms_error_nm(result, estimate)
    joints = _present(result)
    return {
        "estimator": estimate.estimator,
        "joints": {j: _phases(estimate, i, result) for i, j in joints},
        "torque_rms_error_nm": {j: _number(rms[i]) for i, j in joints},
    }


def estimates_summary(
    result: SimulationResult, estimator: str = DEFAULT_ESTIMATOR
) -> dict[str, Any]:
    """The ``estimates`` of ``exotutor simulate --json``: what the estimator makes of the run
    from its measured signals alone (no truth here; the summary has the drawn values)."""
    estimate = estimate_impedance(result, estimator)
    return {
        "estimator": estimator,
        "joints": {j: _phases(estimate, i, None) for i, j in _present(result)},
    }
