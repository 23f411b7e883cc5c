"""The MPC tick's inputs to its solve, compiled: the reference along the horizon, the patient
model the ``assist`` cost predicts with, and the torque the estimator is told was applied.

In NumPy these were a dozen array operations and temporaries per tick (the gait's Fourier
series for all nine columns of every horizon tick, fancy indexing for the patient's
sub-phases, the passive springs' mask), about 80 us of interpreter on the 2-core machine; here
each is one call that writes preallocated arrays. The formulas are those of
:meth:`controller.model.gait.GaitReference.sample_many`, of the NumPy patient model the MPC
used before and of :meth:`controller.model.exoskeleton.Exoskeleton.passive_torque` (the tests
compare them).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.model.gait import GaitReference

Vector = NDArray[np.float64]

LAST_PHASE = 1.0 - 1e-9
"""The horizon stops at the end of the swing's cycle (its phase never wraps into stance)."""


def gait_series(
    gait: GaitReference, velocity: bool = False
) -> tuple[Vector, Vector, Vector, Vector]:
    """(omega, shift, coefficients (2H, 3 or 6), constants (3 or 6,)) of ``gait``'s Fourier
    series: ``q(phase) = sum cos(phase omega - shift) coef + constant``: the angles, and with
    ``velocity`` their velocities too (what a damper on the velocity error needs; no
    acceleration)."""
    columns = 6 if velocity else 3
    coef = np.ascontiguousarray(gait._coef[:, :columns], dtype=float)
    constant = np.ascontiguousarray(gait._constant[:columns], dtype=float)
    omega = np.ascontiguousarray(gait._omega, dtype=float)
    shift = np.ascontiguousarray(gait._shift, dtype=float)
    return omega, shift, coef, constant


@njit(cache=True)
def horizon_reference(
    phase0: float,
    step_phase: float,
    omega: Vector,
    shift: Vector,
    coef: NDArray[np.float64],
    constant: Vector,
    phases: Vector,
    q_ref: NDArray[np.float64],
    qd_ref: NDArray[np.float64],
) -> None:
    """The reference angles at ``phase0 + j step_phase`` (held at :data:`LAST_PHASE`), for
    ``j = 0..N``: ``phases`` (N + 1,) and ``q_ref`` (N + 1, 3) are written, and the reference
    velocities into ``qd_ref`` (N + 1, 3) when ``coef`` has their columns (six; with three,
    ``qd_ref`` is left as it is).

    The phases are evenly spaced until the hold, so each harmonic's cosine is carried from
    tick to tick by the addition theorem (one rotation by ``omega step_phase``) instead of
    calling libm ``2H (N + 1)`` times: the same angles to about 1e-15 rad over the horizon.
    """
    n_harm = omega.shape[0]
    c = np.empty(n_harm)
    s = np.empty(n_harm)
    rc = np.empty(n_harm)
    rs = np.empty(n_harm)
    start = phase0 % 1.0  # the gait's cycle; evenly spaced from here while nothing wraps
    for m in range(n_harm):
        angle = start * omega[m] - shift[m]
        c[m] = math.cos(angle)
        s[m] = math.sin(angle)
        rc[m] = math.cos(omega[m] * step_phase)
        rs[m] = math.sin(omega[m] * step_phase)
    carried = True
    velocity = coef.shape[1] == 6
    for j in range(q_ref.shape[0]):
        phase = min(phase0 + float(j) * step_phase, LAST_PHASE)
        phases[j] = phase
        if j > 0:
            carried = carried and phase == phase0 + float(j) * step_phase and phase < 1.0
        q0, q1, q2 = constant[0], constant[1], constant[2]
        v0, v1, v2 = (constant[3], constant[4], constant[5]) if velocity else (0.0, 0.0, 0.0)
        for m in range(n_harm):
            if j > 0 and carried:  # rotate by one tick: cos(a + d), sin(a + d)
                cm = c[m] * rc[m] - s[m] * rs[m]
                s[m] = s[m] * rc[m] + c[m] * rs[m]
                c[m] = cm
            cm = c[m] if carried else math.cos((phase % 1.0) * omega[m] - shift[m])
            q0 += cm * coef[m, 0]
            q1 += cm * coef[m, 1]
            q2 += cm * coef[m, 2]
            if velocity:
                v0 += cm * coef[m, 3]
                v1 += cm * coef[m, 4]
                v2 += cm * coef[m, 5]
        q_ref[j, 0] = q0
        q_ref[j, 1] = q1
        q_ref[j, 2] = q2
        if velocity:
            qd_ref[j, 0] = v0
            qd_ref[j, 1] = v1
            qd_ref[j, 2] = v2


@njit(cache=True)
def patient_model(
    phases: Vector,
    split_phase: float,
    patient_k: NDArray[np.float64],
    patient_b: NDArray[np.float64],
    q_ref0: Vector,
    x0: Vector,
    tau_user_hat: Vector,
    held: Vector,
    user_k: NDArray[np.float64],
    user_b: NDArray[np.float64],
) -> None:
    """The ``assist`` cost's patient along the horizon (see ``StiffnessMPC._patient_model``):
    the estimated impedance (3, 2) of each tick's sub-phase into ``user_k``, ``user_b``
    (N, 3), and the held torque, what it does not explain at ``x0`` (``[q, q']``), into
    ``held``."""
    for j in range(user_k.shape[0]):
        column = 1 if phases[j] >= split_phase else 0
        for i in range(3):
            user_k[j, i] = patient_k[i, column]
            user_b[j, i] = patient_b[i, column]
    for i in range(3):
        now = user_k[0, i] * (q_ref0[i] - x0[i]) - user_b[0, i] * x0[3 + i]
        held[i] = tau_user_hat[i] - now


@njit(cache=True)
def applied_torque(
    last_tau: Vector,
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    x0: Vector,
    out: Vector,
) -> None:
    """The torque at the joints over the tick that ends at ``x0``: the robot's last command
    plus the passive joints' springs and dampers about their rest (zero gains elsewhere), as
    :meth:`~controller.model.exoskeleton.Exoskeleton.passive_torque` adds them."""
    for i in range(3):
        out[i] = last_tau[i] + (
            -passive_k[i] * (x0[i] - passive_rest[i]) - passive_b[i] * x0[3 + i]
        )
