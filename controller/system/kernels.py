"""One control period of the simulated leg as one compiled call (numba, ``cache=True``).

In Python a period is ``substeps`` RK4 steps of four derivative evaluations, each a dozen
NumPy temporaries and calls (the patient's impedance, the passive springs, the actuator, the
forward dynamics): about 660 us at four sub-steps, most of a 1 kHz period. Here the same
arithmetic runs in one call. It is :meth:`controller.system.leg.SimulatedLeg._derivative`
and :func:`controller.model.integrators.rk4_step` written out per joint, in their order of
operations, so a period equals the Python one to rounding (the tests compare both to 1e-12);
the Python path stays the reference and serves the ``scipy`` integrator.

The patient's target is read from the reference grid the leg tabulates at every RK4 stage
time (multiples of ``h / 2``): stage ``c`` of sub-step ``j`` of tick ``n`` is grid point
``2 (n substeps + j) + {0, 1, 1, 2}``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.model.dynamics import forward_dynamics_terms

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

# Indices into the parameter vector ``p`` of :func:`advance_period`.
(
    P_PASSIVE_K,
    P_PASSIVE_B,
    P_SEA_SPRING,
    P_SEA_INERTIA,
    P_SEA_FRICTION,
    P_SEA_GAIN,
    P_SEA_DAMPING,
    P_SEA_LIMIT,
) = range(8)
N_PARAMS = 8


@njit(cache=True)
def _derivative(
    k: Vector,
    p: Vector,
    passive: NDArray[np.bool_],
    rest: Vector,
    sea: NDArray[np.bool_],
    n_act: int,
    stiffness: Matrix,
    damping: Matrix,
    q_target: Vector,
    col: int,
    tau_cmd: Vector,
    xs: Vector,
    out: Vector,
    torques: Matrix,
) -> None:
    """``out = x'(xs)``; ``torques`` receives (actuator, passive, patient) torque per joint."""
    kp = p[P_SEA_GAIN]
    for i in range(3):
        q = xs[i]
        qd = xs[3 + i]
        tau_user = stiffness[i, col] * (q_target[i] - q) - damping[i, col] * qd
        if n_act > 0:
            theta_m = xs[6 + i]
            omega_m = xs[9 + i]
            tau_spring = p[P_SEA_SPRING] * (theta_m - q)
            tau_motor = (
                (1.0 + kp) * tau_cmd[i] - kp * tau_spring - p[P_SEA_DAMPING] * (omega_m - qd)
            )
            limit = p[P_SEA_LIMIT]
            tau_motor = min(max(tau_motor, -limit), limit)
            accel = (tau_motor - p[P_SEA_FRICTION] * omega_m - tau_spring) / p[P_SEA_INERTIA]
            if sea[i]:
                out[6 + i] = omega_m
                out[9 + i] = accel
                tau_act = tau_spring
            else:
                out[6 + i] = qd
                out[9 + i] = 0.0
                tau_act = 0.0
        else:
            tau_act = tau_cmd[i]
        tau_passive = 0.0
        if passive[i]:
            tau_passive = -p[P_PASSIVE_K] * (q - rest[i]) - p[P_PASSIVE_B] * qd
        torques[0, i] = tau_act
        torques[1, i] = tau_passive
        torques[2, i] = tau_user
        out[i] = qd
    t0 = torques[0, 0] + torques[1, 0] + torques[2, 0]
    t1 = torques[0, 1] + torques[1, 1] + torques[2, 1]
    t2 = torques[0, 2] + torques[1, 2] + torques[2, 2]
    a0, a1, a2 = forward_dynamics_terms(k, xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], t0, t1, t2)
    out[3] = a0
    out[4] = a1
    out[5] = a2


@njit(cache=True)
def advance_period(
    k: Vector,
    p: Vector,
    passive: NDArray[np.bool_],
    rest: Vector,
    sea: NDArray[np.bool_],
    n_act: int,
    stiffness: Matrix,
    damping: Matrix,
    grid_q: Matrix,
    grid_sub: NDArray[np.int8],
    tick: int,
    substeps: int,
    h: float,
    tau_cmd: Vector,
    x: Vector,
    x_out: Vector,
    torques: Matrix,
) -> None:
    """Advance ``x`` by one control period (tick ``tick``) into ``x_out``.

    Args:
        k: leg constants (:attr:`controller.model.dynamics.LegModel.constants`).
        p: the scalar parameters (``P_*`` indices: passive spring and damper, rSEA).
        passive: joints with a passive spring and damper; ``rest`` their rest angles.
        sea: joints an rSEA drives (``n_act`` 6) or ignored (``n_act`` 0: ideal source).
        stiffness, damping: (3, 2) the patient's impedance of this step per sub-phase.
        grid_q, grid_sub: the reference and sub-phase at every stage time.
        tau_cmd: the held command, masked and clipped.
        torques: (3, 3) receives the (actuator, passive, patient) torques at ``x``.
    """
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xt = np.empty(n)
    scratch = np.empty((3, 3))
    x_out[:] = x
    half = 0.5 * h
    sixth = h / 6.0
    g = 2 * tick * substeps
    for j in range(substeps):
        g0 = g + 2 * j
        out = torques if j == 0 else scratch
        _derivative(
            k, p, passive, rest, sea, n_act, stiffness, damping,
            grid_q[g0], grid_sub[g0] - 1, tau_cmd, x_out, k1, out,
        )  # fmt: skip
        for i in range(n):
            xt[i] = x_out[i] + half * k1[i]
        _derivative(
            k, p, passive, rest, sea, n_act, stiffness, damping,
            grid_q[g0 + 1], grid_sub[g0 + 1] - 1, tau_cmd, xt, k2, scratch,
        )  # fmt: skip
        for i in range(n):
            xt[i] = x_out[i] + half * k2[i]
        _derivative(
            k, p, passive, rest, sea, n_act, stiffness, damping,
            grid_q[g0 + 1], grid_sub[g0 + 1] - 1, tau_cmd, xt, k3, scratch,
        )  # fmt: skip
        for i in range(n):
            xt[i] = x_out[i] + h * k3[i]
        _derivative(
            k, p, passive, rest, sea, n_act, stiffness, damping,
            grid_q[g0 + 2], grid_sub[g0 + 2] - 1, tau_cmd, xt, k4, scratch,
        )  # fmt: skip
        for i in range(n):
            x_out[i] = x_out[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
