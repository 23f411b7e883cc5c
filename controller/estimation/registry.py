"""Choosing a patient-torque estimator by name (lazily imported, like the controllers)."""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from controller.dynamics import LegModel
from controller.errors import ConfigError
from controller.estimation.base import MomentumEstimator

ESTIMATORS: dict[str, str] = {
    "observer": "controller.estimation.observer:MomentumObserver",
    "kalman": "controller.estimation.kalman:SeedKalmanEstimator",
    "augmented": "controller.estimation.kalman:AugmentedKalmanEstimator",
}
"""Name -> "module:Class" of every patient-torque estimator."""
DEFAULT_ESTIMATOR = "augmented"


def make_estimator(kind: str, model: LegModel, **params: Any) -> MomentumEstimator:
    """Build an estimator by name, with its keyword parameters.

    Raises:
        ConfigError: an unknown kind, or a parameter the kind does not take or accept.
    """
    try:
        module_name, class_name = ESTIMATORS[kind].split(":")
    except KeyError:
        raise ConfigError(
            f"estimator = {kind!r}: allowed values are {', '.join(ESTIMATORS)}"
        ) from None
    cls = getattr(importlib.import_module(module_name), class_name)
    accepted = [p for p in inspect.signature(cls).parameters if p != "model"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ConfigError(
            f"estimator.{unknown[0]}: not a parameter of estimator {kind!r}; "
            f"allowed: {', '.join(accepted) or 'none'}"
        )
    return cls(model, **params)
