"""The impedance law, shared by the robot's controllers and the simulated patient.

    tau = K (q_d - q) - B q'                                   (seed 002 eqs. 4.30, 4.33, 6.2)

Damping acts on the joint velocity, not on the velocity error, as in the seed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def impedance_torque(
    stiffness_nm_per_rad: NDArray[np.float64],
    damping_nms_per_rad: NDArray[np.float64],
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    qd_rad_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Joint torques (N m) of an impedance with the given per-joint gains."""
    return stiffness_nm_per_rad * (q_desired_rad - q_rad) - damping_nms_per_rad * qd_rad_s
