"""Estimating the patient (seed 002 §4.1-4.2, SPEC §3): torque without a torque sensor, then
the patient's joint stiffness and damping from it.

* :class:`MomentumObserver`: De Luca's generalised-momentum observer (4.8).
* :class:`SeedKalmanEstimator`: the seed's Kalman filter on the momentum (4.12-4.29).
* :class:`AugmentedKalmanEstimator`: our Kalman filter on ``[p, tau_user]``.
* :func:`estimate_impedance` (a simulated session) and :func:`estimate_step_impedance` (one
  finished step, for controllers that learn between steps): least squares per joint, sub-phase
  and step (4.30, 4.31); :class:`ImpedanceTracker`, the recursive form with forgetting for a
  live estimate.

Every estimator uses measured signals only: encoder angles with their noise, the torque the
exoskeleton applied at the joints, the reference and the gait sub-phase.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from controller.estimation.base import MomentumEstimator, PatientTorqueEstimator
from controller.estimation.impedance_ls import (
    ImpedanceEstimate,
    ImpedanceTracker,
    RecursiveLeastSquares,
    StepImpedanceEstimate,
    estimate_impedance,
    estimate_step_impedance,
    torque_rms_error_nm,
)
from controller.estimation.observer import MomentumObserver
from controller.estimation.registry import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator

if TYPE_CHECKING:
    from controller.estimation.kalman import AugmentedKalmanEstimator, SeedKalmanEstimator

_LAZY = {"AugmentedKalmanEstimator", "SeedKalmanEstimator"}
"""Imported on first use: filterpy pulls in scipy.stats (0.4 s), which every ``exotutor``
command would otherwise pay at start-up."""


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module("controller.estimation.kalman"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_ESTIMATOR",
    "ESTIMATORS",
    "AugmentedKalmanEstimator",
    "ImpedanceEstimate",
    "ImpedanceTracker",
    "MomentumEstimator",
    "MomentumObserver",
    "PatientTorqueEstimator",
    "RecursiveLeastSquares",
    "SeedKalmanEstimator",
    "StepImpedanceEstimate",
    "estimate_impedance",
    "estimate_step_impedance",
    "make_estimator",
    "torque_rms_error_nm",
]
