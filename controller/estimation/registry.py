"""Choosing a patient-torque estimator by name (:class:`~controller.registry.Registry`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from controller.registry import Registry

if TYPE_CHECKING:
    from controller.estimation.base import MomentumEstimator
    from controller.model.dynamics import LegModel

ESTIMATORS = Registry(
    "estimator",
    {
        "observer": "controller.estimation.observer:MomentumObserver",
        "kalman": "controller.estimation.kalman:SeedKalmanEstimator",
        "augmented": "controller.estimation.kalman:AugmentedKalmanEstimator",
    },
    param_prefix="estimator",
    positional=("model",),
)
"""Name -> "module:Class" of every patient-torque estimator."""
DEFAULT_ESTIMATOR = "augmented"


def make_estimator(kind: str, model: LegModel, **params: Any) -> MomentumEstimator:
    """Build an estimator by name, with its keyword parameters.

    Raises:
        ConfigError: an unknown kind, or a parameter the kind does not take or accept.
    """
    estimator: MomentumEstimator = ESTIMATORS.build(kind, model, **params)
    return estimator
