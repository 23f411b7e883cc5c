"""Forward kinematics of the sagittal thigh-shank-foot chain (seed 002 Appendix A angles).

One implementation for everything that draws or measures the leg: the model's joint
positions and the 3D view (``backend/viewer.py``) both call :func:`chain_points`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def chain_points(
    q_rad: ArrayLike, lengths_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hip, knee, ankle and toe of one or more legs, hip at the origin, without checks.

    theta_H is the thigh's angle from the forward horizontal; theta_K and theta_A are
    relative, so the absolute link angles are a cumulative sum, and a link at absolute angle
    phi points along ``(cos phi, sin phi)`` (x forward, y up).

    Args:
        q_rad: ``(..., 3)`` model angles, rad.
        lengths_m: ``(3,)`` thigh, shank and foot lengths, m.

    Returns:
        ``(points (..., 4, 2), phi (..., 3))``: positions in m, absolute link angles in rad.
    """
    phi = np.cumsum(np.asarray(q_rad, dtype=float), axis=-1)
    lengths = np.asarray(lengths_m, dtype=float)
    points = np.zeros((*phi.shape[:-1], 4, 2))
    points[..., 1:, 0] = lengths * np.cos(phi)
    points[..., 1:, 1] = lengths * np.sin(phi)
    return np.cumsum(points, axis=-2), phi
