"""The frame's cost readout is the stage cost of the formulation the controller runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.frames import stage_cost
from controller.runtime.telemetry import PACKED_COLUMNS


def _row(**values: float) -> np.ndarray:
    row = np.zeros(len(PACKED_COLUMNS), dtype=np.float32)
    for name, value in values.items():
        row[PACKED_COLUMNS.index(name)] = value
    return row


@pytest.mark.parametrize("k", [10.0, 80.0])
def test_assist_cost_prices_the_spring_and_the_tolerance_and_seed_the_whole_torque(
    k: float,
) -> None:
    e = 0.05  # rad behind the reference at the knee
    row = _row(
        **{
            "q_rad[knee]": 0.3,
            "q_desired_rad[knee]": 0.3 + e,
            "robot_stiffness_nm_per_rad[knee]": k,
            "tau_command_nm[knee]": 7.0,  # spring plus damper: not what assist charges
            "tau_command_nm[hip]": 50.0,  # a joint that is not actuated: never counted
        }
    )
    active = np.array([False, True, False])
    tol = math.radians(5.0)
    tracking, effort = stage_cost(row, active, 1.5e4, 1.0, "assist", tol)
    assert tracking == pytest.approx(1.5e4 * e * e, rel=1e-5)
    assert effort == pytest.approx(k * k * (e * e + tol * tol), rel=1e-5)
    _, seed = stage_cost(row, active, 1.5e4, 1.0, "seed")
    assert seed == pytest.approx(49.0, rel=1e-6)
