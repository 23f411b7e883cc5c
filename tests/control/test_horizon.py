"""The MPC tick's compiled inputs against the NumPy forms they replace."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import passive_impedance
from controller.control.horizon import (
    LAST_PHASE,
    applied_torque,
    gait_series,
    horizon_reference,
    patient_model,
)
from controller.model.conventions import OFFSET_RAD
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference


@pytest.mark.parametrize(("phase0", "speed"), [(0.6, 3.0), (0.93, 4.5), (0.9999, 2.0)])
def test_the_horizon_reference_is_the_gaits_own(phase0: float, speed: float) -> None:
    gait = GaitReference.from_dataset(speed_kmh=speed)
    step = 0.005 / gait.stride_time_s
    n = 20
    phases, q_ref, qd_ref = np.zeros(n + 1), np.zeros((n + 1, 3)), np.zeros((n + 1, 3))
    horizon_reference(phase0, step, *gait_series(gait), phases, q_ref, qd_ref)
    expected = np.minimum(phase0 + np.arange(n + 1) * step, LAST_PHASE)
    want, want_qd, _ = gait.sample_many(expected)
    np.testing.assert_array_equal(phases, expected)
    np.testing.assert_allclose(q_ref, want, rtol=0.0, atol=1e-13)
    assert not qd_ref.any()  # angles only: the velocities are left alone
    q_ref_v = np.zeros_like(q_ref)
    horizon_reference(phase0, step, *gait_series(gait, velocity=True), phases, q_ref_v, qd_ref)
    np.testing.assert_array_equal(q_ref_v, q_ref)
    np.testing.assert_allclose(qd_ref, want_qd, rtol=0.0, atol=1e-11)
    assert np.ptp(q_ref[:, 1]) > 0.0 or phase0 > 0.999  # it moved along the swing


def test_the_patient_model_is_the_numpy_one() -> None:
    rng = np.random.default_rng(3)
    n, split = 20, 0.8
    phases = np.linspace(0.7, 0.9, n + 1)
    patient_k, patient_b = rng.uniform(0, 60, (3, 2)), rng.uniform(0, 3, (3, 2))
    x0, q_ref0, tau_hat = rng.normal(0, 0.3, 6), rng.normal(0, 0.3, 3), rng.normal(0, 5, 3)
    held, user_k, user_b = np.zeros(3), np.zeros((n, 3)), np.zeros((n, 3))
    patient_model(phases, split, patient_k, patient_b, q_ref0, x0, tau_hat, held, user_k, user_b)
    sub = (phases[:-1] >= split).astype(np.intp)
    np.testing.assert_array_equal(user_k, patient_k[:, sub].T)
    np.testing.assert_array_equal(user_b, patient_b[:, sub].T)
    now = user_k[0] * (q_ref0 - x0[:3]) - user_b[0] * x0[3:]
    np.testing.assert_array_equal(held, tau_hat - now)
    assert 0 < sub.sum() < n  # both sub-phases in the horizon


def test_the_applied_torque_adds_the_passive_joints_springs() -> None:
    exo = Exoskeleton.named("knee")  # hip and ankle passive
    pk, pb = passive_impedance(exo)
    rng = np.random.default_rng(4)
    x0, last = rng.normal(0, 0.5, 6), rng.normal(0, 5, 3)
    out = np.zeros(3)
    applied_torque(last, pk, pb, OFFSET_RAD, x0, out)
    np.testing.assert_array_equal(out, last + exo.passive_torque(x0[:3], x0[3:]))
    assert np.any(out != last)
