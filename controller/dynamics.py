"""The planar three-link swing leg of seed 002 Appendix A: H(q), C(q, q'), G(q), q''.

    H(q) q'' + C(q, q') q' + G(q) = tau_robot + tau_user                    (6.7)

with ``q = [theta_H, theta_K, theta_A]`` in the model convention of
:mod:`controller.conventions` (thigh absolute from the forward horizontal, knee and ankle
relative, gravity along -y). The matrices are the Craig (1989) closed form derived from the
Lagrangian ``L = T - V`` with ``T = 1/2 q'^T H q'`` and ``V = sum m_i g y_ci``; ``C`` is built
from the Christoffel symbols of ``H``, so ``H' - 2C`` is skew-symmetric.

Two misprints of Appendix A are corrected here (tests check the physics, not the print):

* ``H12``: the shank term is ``m2 (lc2^2 + l1 lc2 cos theta_K)`` (the seed prints ``2 l1 lc2``;
  with it ``H`` is not the Hessian of the kinetic energy);
* ``C31``: the last term is ``m3 l2 lc3 sin(theta_A) * theta_K'`` (the seed prints
  ``theta_A'``; with it ``H' - 2C`` is not skew-symmetric).

Everything is written with scalar ``math`` calls: at 3x3 this is several times faster than
building numpy matrices, and the MPC of a later issue calls it many times per tick.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.anthropometry import LegParameters

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


class LegModel:
    """Dynamics of the swing leg for one set of segment parameters.

    The parameter products that appear in the matrices are computed once, here, so each call
    costs only the trigonometry and a few multiplications.
    """

    __slots__ = (
        "_a1",
        "_a2",
        "_a3",
        "_a4",
        "_g1",
        "_g2",
        "_g3",
        "_i2",
        "_i3",
        "params",
    )

    def __init__(self, params: LegParameters) -> None:
        self.params = params
        m1, m2, m3 = params.mass_kg
        l1, l2, _ = params.length_m
        c1, c2, c3 = params.com_m
        i1, i2, i3 = params.inertia_kg_m2
        g = params.gravity_m_s2
        # Constant parts of H, by the joint they belong to.
        self._a1 = i1 + i2 + i3 + m1 * c1**2 + m2 * (l1**2 + c2**2) + m3 * (l1**2 + l2**2 + c3**2)
        self._i2 = i2 + i3 + m2 * c2**2 + m3 * (l2**2 + c3**2)
        self._i3 = i3 + m3 * c3**2
        # Coefficients of cos(theta_K), cos(theta_K + theta_A), cos(theta_A) in H.
        self._a2 = m2 * l1 * c2 + m3 * l1 * l2
        self._a3 = m3 * l1 * c3
        self._a4 = m3 * l2 * c3
        # Gravity coefficients of cos(th_H), cos(th_H + th_K), cos(th_H + th_K + th_A).
        self._g1 = (m1 * c1 + (m2 + m3) * l1) * g
        self._g2 = (m2 * c2 + m3 * l2) * g
        self._g3 = m3 * c3 * g

    # -- the three matrices ------------------------------------------------------------------

    def inertia(self, q: Vector) -> Matrix:
        """H(q), the 3x3 symmetric positive-definite inertia matrix (kg m^2)."""
        return np.array(self._inertia_terms(q[1], q[2])).reshape(3, 3)

    def coriolis(self, q: Vector, qd: Vector) -> Matrix:
        """C(q, q'), the Coriolis/centrifugal matrix built from Christoffel symbols (kg m^2/s)."""
        a, b, c = self._coriolis_coefficients(q[1], q[2])
        w1, w2, w3 = qd
        w12 = w1 + w2
        w123 = w12 + w3
        return np.array(
            [
                [-a * w2 - b * w3, -a * w12 - b * w3, -b * w123],
                [a * w1 - c * w3, -c * w3, -c * w123],
                [b * w1 + c * w2, c * w12, 0.0],
            ]
        )

    def gravity(self, q: Vector) -> Vector:
        """G(q), the gravity torques (N m); zero at the hanging equilibrium."""
        return np.array(self._gravity_terms(q[0], q[1], q[2]))

    # -- what the simulator and controllers call ---------------------------------------------

    def forward_dynamics(self, q: Vector, qd: Vector, tau: Vector) -> Vector:
        """q'' = H^-1 (tau - C q' - G), eq. (6.1), for the total joint torque ``tau`` (N m)."""
        h11, h12, h13, _, h22, h23, _, _, h33 = self._inertia_terms(q[1], q[2])
        r1, r2, r3 = self._bias_terms(q, qd)
        b1 = tau[0] - r1
        b2 = tau[1] - r2
        b3 = tau[2] - r3
        # Symmetric 3x3 solve by cofactors: no allocation, no LAPACK call.
        k11 = h22 * h33 - h23 * h23
        k12 = h13 * h23 - h12 * h33
        k13 = h12 * h23 - h13 * h22
        k22 = h11 * h33 - h13 * h13
        k23 = h12 * h13 - h11 * h23
        k33 = h11 * h22 - h12 * h12
        det = h11 * k11 + h12 * k12 + h13 * k13
        return np.array(
            [
                (k11 * b1 + k12 * b2 + k13 * b3) / det,
                (k12 * b1 + k22 * b2 + k23 * b3) / det,
                (k13 * b1 + k23 * b2 + k33 * b3) / det,
            ]
        )

    def inverse_dynamics(self, q: Vector, qd: Vector, qdd: Vector) -> Vector:
        """The joint torque that produces ``qdd`` at (q, q'): H q'' + C q' + G (N m)."""
        h = self._inertia_terms(q[1], q[2])
        r1, r2, r3 = self._bias_terms(q, qd)
        return np.array(
            [
                h[0] * qdd[0] + h[1] * qdd[1] + h[2] * qdd[2] + r1,
                h[3] * qdd[0] + h[4] * qdd[1] + h[5] * qdd[2] + r2,
                h[6] * qdd[0] + h[7] * qdd[1] + h[8] * qdd[2] + r3,
            ]
        )

    def momentum(self, q: Vector, qd: Vector) -> Vector:
        """Generalised momentum p = H(q) q' (seed 002 eq. 4.5), kg m^2/s."""
        return self.inertia(q) @ qd

    def kinetic_energy(self, q: Vector, qd: Vector) -> float:
        """T = 1/2 q'^T H q' (J)."""
        return 0.5 * float(qd @ self.inertia(q) @ qd)

    def potential_energy(self, q: Vector) -> float:
        """V = sum m_i g y_ci (J), zero with the hip at the origin; G = dV/dq."""
        s1 = math.sin(q[0])
        s12 = math.sin(q[0] + q[1])
        s123 = math.sin(q[0] + q[1] + q[2])
        return self._g1 * s1 + self._g2 * s12 + self._g3 * s123

    def energy(self, q: Vector, qd: Vector) -> float:
        """Total mechanical energy T + V (J)."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    def joint_positions(self, q: Vector) -> Matrix:
        """Positions (m) of hip, knee, ankle and toe in the sagittal plane, shape (4, 2)."""
        l1, l2, l3 = self.params.length_m
        a1 = q[0]
        a12 = a1 + q[1]
        a123 = a12 + q[2]
        knee = np.array([l1 * math.cos(a1), l1 * math.sin(a1)])
        ankle = knee + np.array([l2 * math.cos(a12), l2 * math.sin(a12)])
        toe = ankle + np.array([l3 * math.cos(a123), l3 * math.sin(a123)])
        return np.array([[0.0, 0.0], knee, ankle, toe])

    # -- shared scalar kernels ---------------------------------------------------------------

    def _inertia_terms(self, qk: float, qa: float) -> tuple[float, ...]:
        ck = math.cos(qk)
        cka = math.cos(qk + qa)
        ca = math.cos(qa)
        a2, a3, a4 = self._a2 * ck, self._a3 * cka, self._a4 * ca
        h33 = self._i3
        h23 = h33 + a4
        h22 = self._i2 + 2.0 * a4
        h13 = h23 + a3
        h12 = h22 + a2 + a3
        h11 = self._a1 + 2.0 * (a2 + a3 + a4)
        return (h11, h12, h13, h12, h22, h23, h13, h23, h33)

    def _coriolis_coefficients(self, qk: float, qa: float) -> tuple[float, float, float]:
        sk = math.sin(qk)
        ska = math.sin(qk + qa)
        sa = math.sin(qa)
        c = self._a4 * sa
        b = self._a3 * ska + c
        a = self._a2 * sk + self._a3 * ska
        return a, b, c

    def _gravity_terms(self, qh: float, qk: float, qa: float) -> tuple[float, float, float]:
        g3 = self._g3 * math.cos(qh + qk + qa)
        g2 = self._g2 * math.cos(qh + qk) + g3
        g1 = self._g1 * math.cos(qh) + g2
        return g1, g2, g3

    def _bias_terms(self, q: Vector, qd: Vector) -> tuple[float, float, float]:
        """C(q, q') q' + G(q), the torque needed to hold the motion with q'' = 0."""
        qh, qk, qa = q[0], q[1], q[2]
        a, b, c = self._coriolis_coefficients(qk, qa)
        w1, w2, w3 = qd[0], qd[1], qd[2]
        w12 = w1 + w2
        w123 = w12 + w3
        g1, g2, g3 = self._gravity_terms(qh, qk, qa)
        r1 = (-a * w2 - b * w3) * w1 + (-a * w12 - b * w3) * w2 - b * w123 * w3 + g1
        r2 = (a * w1 - c * w3) * w1 - c * w3 * w2 - c * w123 * w3 + g2
        r3 = (b * w1 + c * w2) * w1 + c * w12 * w2 + g3
        return r1, r2, r3
