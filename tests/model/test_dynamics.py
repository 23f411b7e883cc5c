"""The swing-leg model against the physics it must obey and against Appendix A."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.model.anthropometry import (
    ExoskeletonLinks,
    LegParameters,
    Subject,
    human_segments,
    leg_parameters,
)
from controller.model.conventions import HANGING_MODEL_RAD
from controller.model.dynamics import LegModel
from controller.model.integrators import rk4_integrate


def random_states(rng: np.random.Generator, n: int = 20) -> list[tuple[np.ndarray, np.ndarray]]:
    q = rng.uniform(-np.pi, np.pi, size=(n, 3))
    qd = rng.uniform(-6.0, 6.0, size=(n, 3))
    return list(zip(q, qd, strict=True))


def appendix_a(p: LegParameters, q: np.ndarray, qd: np.ndarray):
    """Seed 002 Appendix A written term by term as printed, with its two misprints fixed.

    Fixes (see controller/model/dynamics.py): H12 has m2 (lc2^2 + l1 lc2 cos thK); C31 ends in thK'.
    """
    m1, m2, m3 = p.mass_kg
    l1, l2, _ = p.length_m
    lc1, lc2, lc3 = p.com_m
    I1, I2, I3 = p.inertia_kg_m2
    g = p.gravity_m_s2
    thH, thK, thA = q
    dH, dK, dA = qd
    cK, cA, cKA = math.cos(thK), math.cos(thA), math.cos(thK + thA)
    sK, sA, sKA = math.sin(thK), math.sin(thA), math.sin(thK + thA)
    H11 = (
        I1
        + I2
        + I3
        + m1 * lc1**2
        + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cK)
        + m3 * (l1**2 + l2**2 + lc3**2 + 2 * l1 * l2 * cK + 2 * l1 * lc3 * cKA + 2 * l2 * lc3 * cA)
    )
    H12 = (
        I2
        + I3
        + m2 * (lc2**2 + l1 * lc2 * cK)
        + m3 * (l2**2 + lc3**2 + l1 * l2 * cK + l1 * lc3 * cKA + 2 * l2 * lc3 * cA)
    )
    H13 = I3 + m3 * (lc3**2 + l1 * lc3 * cKA + l2 * lc3 * cA)
    H22 = I2 + I3 + m2 * lc2**2 + m3 * (l2**2 + lc3**2 + 2 * l2 * lc3 * cA)
    H23 = I3 + m3 * (lc3**2 + l2 * lc3 * cA)
    H33 = I3 + m3 * lc3**2
    H = np.array([[H11, H12, H13], [H12, H22, H23], [H13, H23, H33]])
    u = m2 * l1 * lc2 * sK + m3 * l1 * l2 * sK + m3 * l1 * lc3 * sKA
    v = m3 * l1 * lc3 * sKA + m3 * l2 * lc3 * sA
    w = m3 * l2 * lc3 * sA
    C = np.array(
        [
            [-u * dK - v * dA, -u * (dH + dK) - v * dA, -v * (dH + dK + dA)],
            [u * dH - w * dA, -w * dA, -w * (dH + dK + dA)],
            [v * dH + w * dK, w * (dH + dK), 0.0],
        ]
    )
    G = np.array(
        [
            m1 * g * lc1 * math.cos(thH)
            + m2 * g * (l1 * math.cos(thH) + lc2 * math.cos(thH + thK))
            + m3
            * g
            * (l1 * math.cos(thH) + l2 * math.cos(thH + thK) + lc3 * math.cos(thH + thK + thA)),
            m2 * g * lc2 * math.cos(thH + thK)
            + m3 * g * (l2 * math.cos(thH + thK) + lc3 * math.cos(thH + thK + thA)),
            m3 * g * lc3 * math.cos(thH + thK + thA),
        ]
    )
    return H, C, G


def lagrangian_inertia(p: LegParameters, q: np.ndarray) -> np.ndarray:
    """H = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i from the centre-of-mass Jacobians.

    An oracle independent of the closed form: only the chain's geometry goes in.
    """
    l1, l2, _ = p.length_m
    angles = np.cumsum(q)
    H = np.zeros((3, 3))
    for i in range(3):
        jv = np.zeros((2, 3))
        for j in range(i + 1):  # joint j moves link i's COM
            # Position of the COM relative to joint j, differentiated w.r.t. q_j.
            arm = np.zeros(2)
            for k in range(j, i + 1):
                length = p.com_m[i] if k == i else (l1, l2)[k]
                arm += length * np.array([math.cos(angles[k]), math.sin(angles[k])])
            jv[:, j] = [-arm[1], arm[0]]
        jw = np.array([1.0 if j <= i else 0.0 for j in range(3)])
        H += p.mass_kg[i] * jv.T @ jv + p.inertia_kg_m2[i] * np.outer(jw, jw)
    return H


def christoffel_bias(p: LegParameters, q: np.ndarray, qd: np.ndarray, eps: float = 1e-6):
    """C(q, q') q' from numerical derivatives of the Jacobian-built H (Christoffel symbols)."""
    dH = np.zeros((3, 3, 3))  # dH[k] = dH/dq_k
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        dH[k] = (lagrangian_inertia(p, q + e) - lagrangian_inertia(p, q - e)) / (2 * eps)
    out = np.zeros(3)
    for k in range(3):
        for i in range(3):
            for j in range(3):
                gamma = 0.5 * (dH[i][k, j] + dH[j][k, i] - dH[k][i, j])
                out[k] += gamma * qd[i] * qd[j]
    return out


def test_inertia_is_symmetric_positive_definite(leg: LegModel, rng: np.random.Generator) -> None:
    for q, _ in random_states(rng):
        H = leg.inertia(q)
        np.testing.assert_allclose(H, H.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(H) > 0.0)


def test_hdot_minus_2c_is_skew_symmetric(leg: LegModel, rng: np.random.Generator) -> None:
    dt = 1e-6
    for q, qd in random_states(rng):
        h_dot = (leg.inertia(q + qd * dt) - leg.inertia(q - qd * dt)) / (2 * dt)
        N = h_dot - 2.0 * leg.coriolis(q, qd)
        np.testing.assert_allclose(N, -N.T, atol=1e-6)


def test_matches_appendix_a(leg: LegModel, rng: np.random.Generator) -> None:
    for q, qd in random_states(rng):
        H, C, G = appendix_a(leg.params, q, qd)
        np.testing.assert_allclose(leg.inertia(q), H, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(leg.coriolis(q, qd), C, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(leg.gravity(q), G, rtol=1e-12, atol=1e-12)


def test_matches_an_independent_lagrangian_derivation(
    leg: LegModel, rng: np.random.Generator
) -> None:
    for q, qd in random_states(rng, n=8):
        np.testing.assert_allclose(leg.inertia(q), lagrangian_inertia(leg.params, q), atol=1e-10)
        np.testing.assert_allclose(
            leg.coriolis(q, qd) @ qd, christoffel_bias(leg.params, q, qd), atol=1e-5
        )


def test_gravity_is_the_gradient_of_potential_energy(
    leg: LegModel, rng: np.random.Generator
) -> None:
    eps = 1e-6
    for q, _ in random_states(rng, n=8):
        grad = [
            (leg.potential_energy(q + e) - leg.potential_energy(q - e)) / (2 * eps)
            for e in np.eye(3) * eps
        ]
        np.testing.assert_allclose(leg.gravity(q), grad, atol=1e-6)


def test_no_gravity_torque_at_the_hanging_equilibrium(leg: LegModel) -> None:
    np.testing.assert_allclose(leg.gravity(HANGING_MODEL_RAD), 0.0, atol=1e-12)
    # ... and it is a minimum of potential energy: any small tilt raises the leg.
    v0 = leg.potential_energy(HANGING_MODEL_RAD)
    for e in np.eye(3) * 0.05:
        assert leg.potential_energy(HANGING_MODEL_RAD + e) > v0


def test_energy_is_conserved_without_torque_or_damping(leg: LegModel) -> None:
    zero = np.zeros(3)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[3:], leg.forward_dynamics(x[:3], x[3:], zero)])

    # A large swing: thigh 60 deg off vertical, knee and ankle bent, moving.
    x0 = np.array([-np.pi / 2 + 1.0, -0.6, 1.2, 0.5, -1.0, 2.0])
    e_min = leg.potential_energy(HANGING_MODEL_RAD)  # measure energy above the rest state
    e0 = leg.energy(x0[:3], x0[3:]) - e_min
    x1 = rk4_integrate(f, 0.0, x0, 1e-4, 100_000)  # 10 s
    e1 = leg.energy(x1[:3], x1[3:]) - e_min
    assert abs(e1 - e0) / e0 < 1e-3


def test_forward_and_inverse_dynamics_are_inverse(leg: LegModel, rng: np.random.Generator) -> None:
    for q, qd in random_states(rng):
        tau = rng.uniform(-50, 50, size=3)
        qdd = leg.forward_dynamics(q, qd, tau)
        np.testing.assert_allclose(leg.inverse_dynamics(q, qd, qdd), tau, atol=1e-9)
        H, C, G = appendix_a(leg.params, q, qd)
        np.testing.assert_allclose(qdd, np.linalg.solve(H, tau - C @ qd - G), atol=1e-9)


def test_segments_follow_winter_and_add_the_exoskeleton(subject: Subject) -> None:
    bare = human_segments(subject)
    assert bare.mass_kg[0] == pytest.approx(0.100 * subject.mass_kg)
    assert bare.length_m[1] == pytest.approx(0.246 * subject.height_m)
    worn = leg_parameters(subject, ExoskeletonLinks(thigh_kg=2.0, shank_kg=1.5, foot_kg=0.5))
    np.testing.assert_allclose(worn.mass_kg - bare.mass_kg, [2.0, 1.5, 0.5])
    # The bar's COM is at mid-length, farther out than the thigh's (0.433 l): it moves out.
    assert worn.com_m[0] > bare.com_m[0]
    assert np.all(worn.inertia_kg_m2 > bare.inertia_kg_m2)
    free_foot = leg_parameters(subject, ExoskeletonLinks(), worn=(True, True, False))
    assert free_foot.mass_kg[2] == pytest.approx(bare.mass_kg[2])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"height_m": 1.60}, "subject.height_m"),
        ({"height_m": 1.95}, "subject.height_m"),
        ({"mass_kg": -5.0}, "subject.mass_kg"),
    ],
)
def test_subjects_outside_the_fit_are_refused(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        Subject(**kwargs)


def test_accepted_heights_span_the_fit_range() -> None:
    for h in (1.65, 1.77, 1.90):
        assert Subject(height_m=h).height_m == h
