"""Angle conventions: the model's Appendix A angles versus the clinical angles users see.

The dynamics (seed 002, Appendix A) use a planar chain in the sagittal plane, x forward,
y up, gravity along -y, angles counter-clockwise positive seen from the subject's right:

* ``theta_H``: thigh angle, absolute, from the +x (forward) horizontal;
* ``theta_K``: shank relative to thigh;
* ``theta_A``: foot (ankle-to-toe line) relative to shank.

Clinical angles (degrees) follow the gait-lab convention of the reference data (``controller/data/NOTICE.md``): hip flexion +,
knee flexion + (0 = straight knee), ankle dorsiflexion + (0 = foot at right angles to shank).
With the thigh hanging straight down the hip is at 0 deg clinically, -90 deg in the model;
knee flexion turns the shank clockwise; dorsiflexion turns the toes up (counter-clockwise):

    theta_H = +hip   - pi/2
    theta_K = -knee
    theta_A = +ankle + pi/2

Torques map with the same signs (power ``tau * q'`` is the same in both conventions), and so
do stiffness and damping (they multiply a difference of angles of the same joint).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

JOINTS: tuple[str, str, str] = ("hip", "knee", "ankle")
"""Joint names, in the order of the model's generalised coordinates."""

SIGN = np.array([1.0, -1.0, 1.0])
"""Sign of each model angle with respect to its clinical angle."""

OFFSET_RAD = np.array([-np.pi / 2.0, 0.0, np.pi / 2.0])
"""Model angle, in rad, at clinical zero."""

HANGING_MODEL_RAD = np.array([-np.pi / 2.0, 0.0, 0.0])
"""The hanging equilibrium of the chain (all links pointing down), in model coordinates."""


def clinical_deg_to_model_rad(angles_deg: ArrayLike) -> NDArray[np.float64]:
    """Clinical angles (deg, ``[..., 3]``) to model angles (rad)."""
    return SIGN * np.deg2rad(np.asarray(angles_deg, dtype=float)) + OFFSET_RAD


def model_rad_to_clinical_deg(q_rad: ArrayLike) -> NDArray[np.float64]:
    """Model angles (rad, ``[..., 3]``) to clinical angles (deg)."""
    return np.rad2deg(SIGN * (np.asarray(q_rad, dtype=float) - OFFSET_RAD))


def clinical_rate_to_model(rate: ArrayLike) -> NDArray[np.float64]:
    """A clinical velocity, acceleration or torque to the model's signs (units kept)."""
    return SIGN * np.asarray(rate, dtype=float)


def model_rate_to_clinical(rate: ArrayLike) -> NDArray[np.float64]:
    """A model velocity, acceleration or torque to the clinical signs (units kept)."""
    return SIGN * np.asarray(rate, dtype=float)
