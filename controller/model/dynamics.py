"""The planar three-link swing leg of seed 002 Appendix A: H(q), C(q, q'), G(q), q''.

    H(q) q'' + C(q, q') q' + G(q) = tau_robot + tau_user                    (6.7)

with ``q = [theta_H, theta_K, theta_A]`` in the model convention of
:mod:`controller.model.conventions` (thigh absolute from the forward horizontal, knee and ankle
relative, gravity along -y). The matrices are the Craig (1989) closed form derived from the
Lagrangian ``L = T - V`` with ``T = 1/2 q'^T H q'`` and ``V = sum m_i g y_ci``; ``C`` is built
from the Christoffel symbols of ``H``, so ``H' - 2C`` is skew-symmetric.

Two misprints of Appendix A are corrected here (tests check the physics, not the print):

* ``H12``: the shank term is ``m2 (lc2^2 + l1 lc2 cos theta_K)`` (the seed prints ``2 l1 lc2``;
  with it ``H`` is not the Hessian of the kinetic energy);
* ``C31``: the last term is ``m3 l2 lc3 sin(theta_A) * theta_K'`` (the seed prints
  ``theta_A'``; with it ``H' - 2C`` is not skew-symmetric).

The closed form lives once, in the scalar kernels below, compiled by numba: the simulator calls
them from Python, and the optimisers' rollouts (:mod:`controller.control.rollout`) call them from
compiled code, thousands of times per control tick. ``k`` is the vector of parameter products
:attr:`LegModel.constants` (see :func:`model_constants`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.model.anthropometry import LegParameters
from controller.model.kinematics import chain_points

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

# Indices into the constants vector ``k``.
_A1, _I2, _I3, _A2, _A3, _A4, _G1, _G2, _G3 = range(9)


def model_constants(params: LegParameters) -> Vector:
    """The parameter products the matrices need, computed once per leg.

    ``[a1, i2, i3, a2, a3, a4, g1, g2, g3]``: the constant parts of H for the hip, knee and
    ankle rows; the coefficients of cos(th_K), cos(th_K + th_A), cos(th_A) in H; and the
    gravity coefficients of cos(th_H), cos(th_H + th_K), cos(th_H + th_K + th_A).
    """
    m1, m2, m3 = params.mass_kg
    l1, l2, _ = params.length_m
    c1, c2, c3 = params.com_m
    i1, i2, i3 = params.inertia_kg_m2
    g = params.gravity_m_s2
    return np.array(
        [
            i1 + i2 + i3 + m1 * c1**2 + m2 * (l1**2 + c2**2) + m3 * (l1**2 + l2**2 + c3**2),
            i2 + i3 + m2 * c2**2 + m3 * (l2**2 + c3**2),
            i3 + m3 * c3**2,
            m2 * l1 * c2 + m3 * l1 * l2,
            m3 * l1 * c3,
            m3 * l2 * c3,
            (m1 * c1 + (m2 + m3) * l1) * g,
            (m2 * c2 + m3 * l2) * g,
            m3 * c3 * g,
        ]
    )


# -- compiled scalar kernels (the closed form, once) -------------------------------------------


@njit(cache=True)
def inertia_from_cosines(
    k: Vector, cos_k: float, cos_ka: float, cos_a: float
) -> tuple[float, float, float, float, float, float]:
    """(h11, h12, h13, h22, h23, h33) from cos(th_K), cos(th_K + th_A), cos(th_A)."""
    a2 = k[_A2] * cos_k
    a3 = k[_A3] * cos_ka
    a4 = k[_A4] * cos_a
    h33 = k[_I3]
    h23 = h33 + a4
    h22 = k[_I2] + 2.0 * a4
    h13 = h23 + a3
    h12 = h22 + a2 + a3
    h11 = k[_A1] + 2.0 * (a2 + a3 + a4)
    return h11, h12, h13, h22, h23, h33


@njit(cache=True)
def inertia_terms(
    k: Vector, qk: float, qa: float
) -> tuple[float, float, float, float, float, float]:
    """(h11, h12, h13, h22, h23, h33) of the symmetric H(q)."""
    return inertia_from_cosines(k, math.cos(qk), math.cos(qk + qa), math.cos(qa))


@njit(cache=True)
def coriolis_from_sines(
    k: Vector, sin_k: float, sin_ka: float, sin_a: float
) -> tuple[float, float, float]:
    """(a, b, c) of :func:`coriolis_coefficients` from sin(th_K), sin(th_K + th_A), sin(th_A)."""
    c = k[_A4] * sin_a
    b = k[_A3] * sin_ka + c
    a = k[_A2] * sin_k + k[_A3] * sin_ka
    return a, b, c


@njit(cache=True)
def coriolis_coefficients(k: Vector, qk: float, qa: float) -> tuple[float, float, float]:
    """(a, b, c): C(q, q') is linear in q' with these three sine combinations."""
    return coriolis_from_sines(k, math.sin(qk), math.sin(qk + qa), math.sin(qa))


@njit(cache=True)
def gravity_from_cosines(
    k: Vector, cos_h: float, cos_hk: float, cos_hka: float
) -> tuple[float, float, float]:
    """G(q) from cos(th_H), cos(th_H + th_K), cos(th_H + th_K + th_A), N m."""
    g3 = k[_G3] * cos_hka
    g2 = k[_G2] * cos_hk + g3
    g1 = k[_G1] * cos_h + g2
    return g1, g2, g3


@njit(cache=True)
def gravity_terms(k: Vector, qh: float, qk: float, qa: float) -> tuple[float, float, float]:
    """G(q), N m."""
    return gravity_from_cosines(k, math.cos(qh), math.cos(qh + qk), math.cos(qh + qk + qa))


@njit(cache=True)
def _bias(
    a: float, b: float, c: float, g: tuple[float, float, float], w1: float, w2: float, w3: float
) -> tuple[float, float, float]:
    """C(q, q') q' + G(q) from the Coriolis coefficients and G."""
    w12 = w1 + w2
    w123 = w12 + w3
    g1, g2, g3 = g
    r1 = (-a * w2 - b * w3) * w1 + (-a * w12 - b * w3) * w2 - b * w123 * w3 + g1
    r2 = (a * w1 - c * w3) * w1 - c * w3 * w2 - c * w123 * w3 + g2
    r3 = (b * w1 + c * w2) * w1 + c * w12 * w2 + g3
    return r1, r2, r3


@njit(cache=True)
def bias_terms(
    k: Vector, qh: float, qk: float, qa: float, w1: float, w2: float, w3: float
) -> tuple[float, float, float]:
    """C(q, q') q' + G(q): the torque that holds the motion with q'' = 0."""
    a, b, c = coriolis_coefficients(k, qk, qa)
    return _bias(a, b, c, gravity_terms(k, qh, qk, qa), w1, w2, w3)


@njit(cache=True)
def _solve_symmetric(
    h: tuple[float, float, float, float, float, float], b1: float, b2: float, b3: float
) -> tuple[float, float, float]:
    """H^-1 b by the cofactors of the symmetric 3x3 H = (h11, h12, h13, h22, h23, h33)."""
    h11, h12, h13, h22, h23, h33 = h
    k11 = h22 * h33 - h23 * h23
    k12 = h13 * h23 - h12 * h33
    k13 = h12 * h23 - h13 * h22
    k22 = h11 * h33 - h13 * h13
    k23 = h12 * h13 - h11 * h23
    k33 = h11 * h22 - h12 * h12
    det = h11 * k11 + h12 * k12 + h13 * k13
    return (
        (k11 * b1 + k12 * b2 + k13 * b3) / det,
        (k12 * b1 + k22 * b2 + k23 * b3) / det,
        (k13 * b1 + k23 * b2 + k33 * b3) / det,
    )


@njit(cache=True)
def forward_dynamics_terms(
    k: Vector,
    qh: float,
    qk: float,
    qa: float,
    w1: float,
    w2: float,
    w3: float,
    t1: float,
    t2: float,
    t3: float,
) -> tuple[float, float, float]:
    """q'' = H^-1 (tau - C q' - G) by a cofactor solve of the symmetric 3x3 system."""
    r1, r2, r3 = bias_terms(k, qh, qk, qa, w1, w2, w3)
    return _solve_symmetric(inertia_terms(k, qk, qa), t1 - r1, t2 - r2, t3 - r3)


Trig = tuple[float, float, float, float, float, float]
"""``(sin th_H, cos th_H, sin th_K, cos th_K, sin th_A, cos th_A)``: a value, not an array, so
compiled callers pass it without reference counting."""


@njit(cache=True)
def forward_dynamics_trig(
    k: Vector,
    sc: Trig,
    w1: float,
    w2: float,
    w3: float,
    t1: float,
    t2: float,
    t3: float,
) -> tuple[float, float, float]:
    """:func:`forward_dynamics_terms` at the angles whose sines and cosines are ``sc``.

    The sums of angles come from the addition theorems, so a caller that carries ``sc``
    along a trajectory (:func:`rotate_trig`) spends no transcendental call per step; the
    result equals the angle form to rounding (about 1e-15 relative).
    """
    sh, ch, sk, ck, sa, ca = sc
    cka = ck * ca - sk * sa
    ska = sk * ca + ck * sa
    chk = ch * ck - sh * sk
    shk = sh * ck + ch * sk
    chka = chk * ca - shk * sa
    a, b, c = coriolis_from_sines(k, sk, ska, sa)
    r1, r2, r3 = _bias(a, b, c, gravity_from_cosines(k, ch, chk, chka), w1, w2, w3)
    return _solve_symmetric(inertia_from_cosines(k, ck, cka, ca), t1 - r1, t2 - r2, t3 - r3)


_SMALL_ANGLE = 0.1
"""rad: below it the Taylor series of :func:`rotate_trig` are exact to rounding."""
_S3, _S5, _S7, _S9 = -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0
_C2, _C4, _C6, _C8 = -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0


@njit(cache=True)
def _rotate(s: float, c: float, d: float) -> tuple[float, float]:
    """(sin, cos) of ``x + d`` from those of ``x``."""
    if abs(d) < _SMALL_ANGLE:  # Horner with the reciprocals: no division on the chain
        d2 = d * d
        sd = d * (1.0 + d2 * (_S3 + d2 * (_S5 + d2 * (_S7 + d2 * _S9))))
        cd = 1.0 + d2 * (_C2 + d2 * (_C4 + d2 * (_C6 + d2 * _C8)))
    else:
        sd = math.sin(d)
        cd = math.cos(d)
    return s * cd + c * sd, c * cd - s * sd


@njit(cache=True)
def trig_of(qh: float, qk: float, qa: float) -> Trig:
    """``sc`` (see :data:`Trig`) of the angles ``qh, qk, qa``."""
    return (
        math.sin(qh), math.cos(qh), math.sin(qk), math.cos(qk), math.sin(qa), math.cos(qa)
    )  # fmt: skip


@njit(cache=True)
def rotate_trig(sc: Trig, d1: float, d2: float, d3: float) -> Trig:
    """``sc`` advanced by the angle steps ``d1, d2, d3``: the addition theorems, with sin and
    cos of a step by their Taylor series (error below 1e-16 for steps under 0.1 rad; a larger
    step calls libm)."""
    s1, c1 = _rotate(sc[0], sc[1], d1)
    s2, c2 = _rotate(sc[2], sc[3], d2)
    s3, c3 = _rotate(sc[4], sc[5], d3)
    return s1, c1, s2, c2, s3, c3


class LegModel:
    """Dynamics of the swing leg for one set of segment parameters (numpy in, numpy out)."""

    __slots__ = ("constants", "params")

    def __init__(self, params: LegParameters) -> None:
        self.params = params
        self.constants = model_constants(params)
        self.constants.setflags(write=False)

    # -- the three matrices ------------------------------------------------------------------

    def inertia(self, q: Vector) -> Matrix:
        """H(q), the 3x3 symmetric positive-definite inertia matrix (kg m^2)."""
        h11, h12, h13, h22, h23, h33 = inertia_terms(self.constants, q[1], q[2])
        return np.array([[h11, h12, h13], [h12, h22, h23], [h13, h23, h33]])

    def coriolis(self, q: Vector, qd: Vector) -> Matrix:
        """C(q, q'), the Coriolis/centrifugal matrix built from Christoffel symbols (kg m^2/s)."""
        a, b, c = coriolis_coefficients(self.constants, q[1], q[2])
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
        return np.array(gravity_terms(self.constants, q[0], q[1], q[2]))

    # -- what the simulator and controllers call ---------------------------------------------

    def forward_dynamics(self, q: Vector, qd: Vector, tau: Vector) -> Vector:
        """q'' = H^-1 (tau - C q' - G), eq. (6.1), for the total joint torque ``tau`` (N m)."""
        return np.array(
            forward_dynamics_terms(
                self.constants, q[0], q[1], q[2], qd[0], qd[1], qd[2], tau[0], tau[1], tau[2]
            )
        )

    def inverse_dynamics(self, q: Vector, qd: Vector, qdd: Vector) -> Vector:
        """The joint torque that produces ``qdd`` at (q, q'): H q'' + C q' + G (N m)."""
        return self.inertia(q) @ qdd + np.array(
            bias_terms(self.constants, q[0], q[1], q[2], qd[0], qd[1], qd[2])
        )

    def momentum(self, q: Vector, qd: Vector) -> Vector:
        """Generalised momentum p = H(q) q' (seed 002 eq. 4.5), kg m^2/s."""
        return self.inertia(q) @ qd

    def kinetic_energy(self, q: Vector, qd: Vector) -> float:
        """T = 1/2 q'^T H q' (J)."""
        return 0.5 * float(qd @ self.inertia(q) @ qd)

    def potential_energy(self, q: Vector) -> float:
        """V = sum m_i g y_ci (J), zero with the hip at the origin; G = dV/dq."""
        k = self.constants
        return (
            k[_G1] * math.sin(q[0])
            + k[_G2] * math.sin(q[0] + q[1])
            + k[_G3] * math.sin(q[0] + q[1] + q[2])
        )

    def energy(self, q: Vector, qd: Vector) -> float:
        """Total mechanical energy T + V (J)."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)

    def joint_positions(self, q: Vector) -> Matrix:
        """Positions (m) of hip, knee, ankle and toe in the sagittal plane, shape (4, 2)."""
        return chain_points(q, self.params.length_m)[0]
