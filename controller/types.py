"""Small value types passed between the blocks of the control loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class JointState:
    """What the controller sees of the leg at one tick, model convention.

    In simulation these are the *measured* signals (encoder noise, filtered velocity), never
    the simulator's hidden truth.
    """

    t_s: float
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class StepRecord:
    """The measured signals of one finished swing phase, handed to controllers that learn
    between steps (the per-step optimum, :mod:`controller.control.optimal`). Arrays are (ticks, 3)."""

    index: int
    t_s: NDArray[np.float64]
    phase: NDArray[np.float64]
    subphase: NDArray[np.int8]
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    q_desired_rad: NDArray[np.float64]
    tau_robot_nm: NDArray[np.float64]
