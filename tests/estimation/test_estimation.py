"""Patient-torque estimators: oracles for each filter, the shared front end and the protocol."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.control.base import Transparent
from controller.errors import ConfigError
from controller.estimation.base import PatientTorqueEstimator, _front_terms
from controller.estimation.impedance_ls import estimate_impedance, leg_model
from controller.estimation.kalman import AugmentedKalmanEstimator, SeedKalmanEstimator
from controller.estimation.observer import MomentumObserver
from controller.estimation.registry import ESTIMATORS, make_estimator
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.sim.simulator import Simulator
from controller.system.patient import JointImpedance, Patient
from controller.system.result import SimulationResult
from controller.system.setup import Sensors, SimulationSetup

DT_S = 0.005


@pytest.fixture(scope="module")
def noise_free() -> SimulationResult:
    """Two swing phases, no robot torque, exact encoders, and a patient whose impedance is the
    same in both sub-phases (so the true torque has no jump for the tick grid to blur)."""
    same = {
        joint: JointImpedance(((k, k), (k, k)), ((b, b), (b, b)))
        for joint, k, b in (("hip", 150.0, 10.0), ("knee", 120.0, 5.0), ("ankle", 60.0, 1.0))
    }
    setup = SimulationSetup(
        exoskeleton=Exoskeleton.named("knee"),
        patient=Patient.from_preset("healthy", overrides=same),
        sensors=Sensors(angle_noise_std_deg=0.0),
        seed=4,
    )
    return Simulator(setup, Transparent()).run(2)


def _run(est, result: SimulationResult, step: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Estimates and the response to the true patient torque, both aligned to their samples."""
    q, qd = result.q_measured_rad[step], result.qd_measured_rad_s[step]
    tau, truth = result.tau_robot_nm[step], result.tau_user_nm[step]
    est.reset(q[0], qd[0])
    out, resp = [], []
    for k in range(1, q.shape[0]):
        out.append(est.update(q[k], qd[k], tau[k - 1], result.setup.dt_s))
        resp.append(est.response(truth[k - est.delay_ticks]))
    return np.array(out), np.array(resp)


def test_front_end_kernel_matches_the_leg_model(leg: LegModel, rng: np.random.Generator) -> None:
    # Two implementations: the compiled front end against LegModel's public matrices.
    for _ in range(5):
        q, q1, q2 = rng.uniform(-2.0, 2.0, (3, 3))
        out = np.zeros(9)
        _front_terms(leg.constants, q, q1, q2, DT_S, DT_S, out)
        v = (q - q2) / (2 * DT_S)
        np.testing.assert_allclose(out[:3], leg.momentum(0.5 * (q + q1), (q - q1) / DT_S))
        np.testing.assert_allclose(out[3:6], v)
        np.testing.assert_allclose(
            out[6:], leg.coriolis(q1, v).T @ v - leg.gravity(q1), rtol=1e-10, atol=1e-9
        )


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_estimate_is_the_estimators_own_filter_of_the_true_torque(
    kind: str, noise_free: SimulationResult
) -> None:
    """With exact encoders every estimator's output is its (lag) filter applied to the true
    patient torque: the momentum balance closes to within discretisation error."""
    est = make_estimator(kind, leg_model(noise_free))
    out, resp = _run(est, noise_free)
    err = (out - resp)[1:]
    scale = np.sqrt(np.mean(resp[1:] ** 2, axis=0))
    # 0.5 % of each joint's torque: second-order discretisation, passive damping held a tick.
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 0.005 * scale)
    assert np.all(np.isfinite(out))


def test_observer_follows_a_first_order_lag_of_gain_ki(leg: LegModel) -> None:
    # Seed 002 eq. 4.7: r' = K_I (tau - r); a step of torque is followed as 1 - exp(-K_I t).
    gains = np.array([20.0, 50.0, 200.0])
    obs = MomentumObserver(leg, gain_per_s=gains)
    q = np.array([-1.6, -0.3, 1.5])
    obs.reset(q, np.zeros(3))
    ticks = 40
    got = []
    for _ in range(ticks):
        obs.update(q, np.zeros(3), leg.gravity(q), DT_S)  # the robot holds the leg still
        got.append(obs.response(np.ones(3)))
    # The first update repeats the reset's sample (ignored), the second starts the filter.
    t = np.arange(1, ticks - 1) * DT_S
    np.testing.assert_allclose(np.array(got)[2:], 1.0 - np.exp(-np.outer(t, gains)), atol=1e-12)


def test_observer_sees_no_torque_on_a_leg_held_by_the_robot(leg: LegModel) -> None:
    # The robot holds the leg still against gravity: the patient does nothing.
    obs = MomentumObserver(leg)
    q = np.array([-1.2, -0.7, 1.4])
    obs.reset(q, np.zeros(3))
    for _ in range(20):
        tau_hat = obs.update(q, np.zeros(3), leg.gravity(q), DT_S)
    np.testing.assert_allclose(tau_hat, 0.0, atol=1e-9)


def test_seed_kalman_gain_reaches_the_riccati_solution(leg: LegModel) -> None:
    # With the leg still the Jacobian vanishes and Q = R = q I: the scalar Riccati equation
    # P = (P + Q) R / (P + Q + R) gives the gain (sqrt(5) - 1) / 2, the golden ratio.
    est = SeedKalmanEstimator(leg)
    q = np.array([-1.4, -0.2, 1.6])
    est.reset(q, np.zeros(3))
    for _ in range(60):
        tau_hat = est.update(q, np.zeros(3), leg.gravity(q), DT_S)
    # Forward differences leave an O(Delta) Jacobian at rest: 1e-5 off the exact gain.
    np.testing.assert_allclose(est._kf.K, (math.sqrt(5.0) - 1.0) / 2.0 * np.eye(3), atol=1e-5)
    np.testing.assert_allclose(tau_hat, 0.0, atol=1e-9)


def test_seed_kalman_jacobian_agrees_with_central_differences(
    leg: LegModel, rng: np.random.Generator
) -> None:
    # Eqs. 4.22-4.27 (forward differences, Delta = 0.001) against a finer central difference.
    est = SeedKalmanEstimator(leg)
    for _ in range(3):
        q, qd = rng.uniform(-1.5, 1.5, 3), rng.uniform(-4.0, 4.0, 3)
        h_inv = np.linalg.inv(leg.inertia(q))

        def f(p: np.ndarray, q: np.ndarray = q, h_inv: np.ndarray = h_inv) -> np.ndarray:
            w = h_inv @ p
            return leg.coriolis(q, w).T @ w

        p0, eps = leg.inertia(q) @ qd, 1e-6
        central = np.column_stack(
            [(f(p0 + eps * e) - f(p0 - eps * e)) / (2 * eps) for e in np.eye(3)]
        )
        jac = est.jacobian(q, qd)
        assert jac[0] == pytest.approx(np.zeros(3), abs=1e-12)  # no Coriolis torque at the hip
        np.testing.assert_allclose(jac, central, atol=5e-3 * np.abs(central).max())


def test_augmented_filter_is_unbiased_for_a_constant_torque(leg: LegModel) -> None:
    # A constant patient torque through the random-walk model: the estimate settles on it.
    est = AugmentedKalmanEstimator(leg)
    q = np.array([-1.5, -0.1, 1.4])
    est.reset(q, np.zeros(3))
    torque = np.array([3.0, -2.0, 0.5])
    for _ in range(200):
        est.update(q, np.zeros(3), leg.gravity(q), DT_S)
        y = est.response(torque)
    np.testing.assert_allclose(y, torque, rtol=1e-6)


def test_estimation_reads_no_truth(noise_free: SimulationResult) -> None:
    """Hide everything the simulator knows but a controller could not: nothing changes."""
    noisy = Simulator(dataclasses.replace(noise_free.setup, sensors=Sensors()), Transparent()).run(
        2
    )
    hidden = dataclasses.replace(
        noisy,
        q_rad=np.full_like(noisy.q_rad, np.nan),
        qd_rad_s=np.full_like(noisy.qd_rad_s, np.nan),
        tau_user_nm=np.full_like(noisy.tau_user_nm, np.nan),
        patient_stiffness_nm_per_rad=np.full_like(noisy.patient_stiffness_nm_per_rad, np.nan),
        patient_damping_nms_per_rad=np.full_like(noisy.patient_damping_nms_per_rad, np.nan),
    )
    a, b = estimate_impedance(noisy), estimate_impedance(hidden)
    np.testing.assert_array_equal(a.stiffness_nm_per_rad, b.stiffness_nm_per_rad)
    np.testing.assert_array_equal(a.tau_user_nm, b.tau_user_nm)
    assert np.all(np.isfinite(a.stiffness_nm_per_rad))


@pytest.mark.parametrize("kind", list(ESTIMATORS))
def test_every_estimator_implements_the_protocol(kind: str, leg: LegModel) -> None:
    est = make_estimator(kind, leg)
    assert isinstance(est, PatientTorqueEstimator)
    assert est.kind == kind


def test_make_estimator_refuses_what_it_does_not_know(leg: LegModel) -> None:
    with pytest.raises(ConfigError, match="observer, kalman, augmented"):
        make_estimator("crystal-ball", leg)
    with pytest.raises(ConfigError, match=r"estimator.gain: not a parameter .* gain_per_s"):
        make_estimator("observer", leg, gain=3.0)
    with pytest.raises(ConfigError, match=r"estimator.gain_per_s = -1.0: allowed range is 0 <"):
        make_estimator("observer", leg, gain_per_s=-1.0)
    with pytest.raises(ConfigError, match=r"angle_noise_std_deg = 9\.0: allowed range is 0-5"):
        make_estimator("augmented", leg, angle_noise_std_deg=9.0)
    with pytest.raises(ConfigError, match=r"estimator\.process_noise"):
        make_estimator("kalman", leg, process_noise=0.0)


def test_update_refuses_bad_calls(leg: LegModel) -> None:
    obs = MomentumObserver(leg)
    with pytest.raises(RuntimeError, match="reset"):
        obs.update(np.zeros(3), np.zeros(3), np.zeros(3), DT_S)
    obs.reset(np.zeros(3), np.zeros(3))
    with pytest.raises(ConfigError, match=r"dt_s = 0\.0"):
        obs.update(np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(ConfigError, match=r"one value per joint \(3,\)"):
        obs.update(np.zeros(2), np.zeros(3), np.zeros(3), DT_S)


def test_the_reset_sample_given_again_changes_nothing(noise_free: SimulationResult) -> None:
    # A controller may reset and update on the same first tick: the estimates must not move.
    q, qd = noise_free.q_measured_rad[0], noise_free.qd_measured_rad_s[0]
    tau, dt = noise_free.tau_robot_nm[0], noise_free.setup.dt_s
    plain, twice = (make_estimator("augmented", leg_model(noise_free)) for _ in range(2))
    plain.reset(q[0], qd[0])
    twice.reset(q[0], qd[0])
    np.testing.assert_array_equal(twice.update(q[0], qd[0], np.zeros(3), dt), np.zeros(3))
    for k in range(1, 30):
        np.testing.assert_array_equal(
            plain.update(q[k], qd[k], tau[k - 1], dt), twice.update(q[k], qd[k], tau[k - 1], dt)
        )
