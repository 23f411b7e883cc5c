"""The impedance law, shared by the robot's controllers and the simulated patient.

    tau = K (q_d - q) + B (q'_d - q')

Where the damper acts (``damping_on``):

* ``"velocity"`` (seed 002 eqs. 4.30, 4.33, 6.2): ``q'_d = 0``, the damper brakes the joint's
  own velocity, ``tau = K (q_d - q) - B q'``. The simulated patient's law, and the robot's in
  the seed's studies. On a robot that drives a swinging leg it brakes the swing itself: at the
  product's 2 N m s/rad and a knee swinging at 5-6 rad/s it opposes the motion with 10-12 N m,
  more than the spring's help, so an adaptive controller tracked *worse* than no robot.
* ``"velocity_error"`` (the adaptive controllers' default): ``q'_d`` is the reference's
  velocity, the damper damps the deviation from the reference motion and is zero on it.

One law in two forms: :func:`impedance_torque` on NumPy arrays (the controllers' applied
torque, the patient) and :func:`impedance_law` compiled, per joint, inside the prediction
rollouts (:mod:`controller.control.rollout`); with ``q'_d = 0`` both give the seed's form to
the last bit (``x + b (0 - v)`` is ``x - b v`` in IEEE arithmetic).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.errors import ConfigError

DAMPING_ON = ("velocity_error", "velocity")
"""Where the robot's damper acts: on the error to the reference's velocity, or (the seed's
law) on the joint's own velocity."""
SEED_DAMPING_ON = "velocity"
"""The seed's law: what its studies and tables run with."""


def check_damping_on(value: str) -> str:
    """``value`` when it is one of :data:`DAMPING_ON`.

    Raises:
        ConfigError: naming ``controller.damping_on`` and the allowed values.
    """
    if value not in DAMPING_ON:
        raise ConfigError(
            f"controller.damping_on = {value!r}: allowed values are {', '.join(DAMPING_ON)}"
        )
    return value


def damping_target(
    damping_on: str, qd_reference_rad_s: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """The velocity the damper pulls towards, as :func:`impedance_torque` takes it: the
    reference's (``velocity_error``), or None (the seed's law, the damper on ``-q'``)."""
    return None if damping_on == SEED_DAMPING_ON else qd_reference_rad_s


@njit(cache=True)
def impedance_law(
    stiffness: float, damping: float, q_desired: float, q: float, qd_desired: float, qd: float
) -> float:
    """One joint's torque (N m): the compiled form of :func:`impedance_torque`."""
    return stiffness * (q_desired - q) + damping * (qd_desired - qd)


def impedance_torque(
    stiffness_nm_per_rad: NDArray[np.float64],
    damping_nms_per_rad: NDArray[np.float64],
    q_desired_rad: NDArray[np.float64],
    q_rad: NDArray[np.float64],
    qd_rad_s: NDArray[np.float64],
    qd_desired_rad_s: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Joint torques (N m) of an impedance with the given per-joint gains; the damper acts on
    ``qd_desired_rad_s - qd_rad_s`` (on ``-qd_rad_s``, the seed's law, when it is None)."""
    velocity_error = -qd_rad_s if qd_desired_rad_s is None else qd_desired_rad_s - qd_rad_s
    return stiffness_nm_per_rad * (q_desired_rad - q_rad) + damping_nms_per_rad * velocity_error
