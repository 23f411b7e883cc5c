"""The compiled estimator steps against their references: filterpy for the augmented Kalman
filter, the NumPy law for the observer (equal within 1e-9 on a noisy closed-loop run)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import Transparent
from controller.estimation.impedance_ls import leg_model
from controller.estimation.kalman import AugmentedKalmanEstimator
from controller.estimation.kernels import augmented_kalman_step
from controller.estimation.observer import MomentumObserver
from controller.model.exoskeleton import Exoskeleton
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.result import SimulationResult
from controller.system.setup import Sensors, SimulationSetup


@pytest.fixture(scope="module")
def noisy() -> SimulationResult:
    """Two swing phases of a moderately impaired patient, noisy encoders, a robot torque."""
    setup = SimulationSetup(
        exoskeleton=Exoskeleton.named("knee"),
        patient=Patient.from_preset("moderate"),
        sensors=Sensors(angle_noise_std_deg=0.05),
        seed=11,
    )
    return Simulator(setup, Transparent()).run(2)


def _feed(est, result: SimulationResult, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Estimates and responses to a made-up signal over one step (ticks of varying length)."""
    q, qd, tau = (
        result.q_measured_rad[step],
        result.qd_measured_rad_s[step],
        result.tau_robot_nm[step],
    )
    rng = np.random.default_rng(step)
    est.reset(q[0], qd[0])
    out, resp = [], []
    for k in range(1, q.shape[0]):
        dt = result.setup.dt_s * (1.0 + 0.2 * rng.uniform(-1.0, 1.0) * (k % 7 == 0))
        out.append(est.update(q[k], qd[k], tau[k - 1] + 3.0 * np.sin(0.1 * k), dt))
        resp.append(est.response(np.array([np.cos(0.05 * k), 1.0, -0.5 * k / q.shape[0]])))
    return np.array(out), np.array(resp)


@pytest.mark.parametrize(
    ("cls", "params"),
    [
        (AugmentedKalmanEstimator, {}),
        (AugmentedKalmanEstimator, {"angle_noise_std_deg": 0.0, "torque_rate_nm_per_s": 50.0}),
        (MomentumObserver, {}),
        (MomentumObserver, {"gain_per_s": (5.0, 200.0, 3000.0)}),
    ],
)
def test_compiled_step_equals_its_reference(cls, params, noisy: SimulationResult) -> None:
    model = leg_model(noisy)
    compiled, reference = cls(model, **params), cls(model, reference=True, **params)
    for step in range(2):
        tau_c, resp_c = _feed(compiled, noisy, step)
        tau_r, resp_r = _feed(reference, noisy, step)
        scale = max(1.0, float(np.abs(tau_r).max()))
        np.testing.assert_allclose(tau_c, tau_r, rtol=0.0, atol=1e-9 * scale)
        np.testing.assert_allclose(resp_c, resp_r, rtol=0.0, atol=1e-9)
        assert np.abs(tau_r).max() > 0.1  # the run exercised the filters


def test_kalman_kernel_keeps_the_covariance_symmetric_and_gain_as_filterpy() -> None:
    # One step from a random state and covariance against filterpy's predict + update.
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(5)
    model = leg_model(
        Simulator(SimulationSetup(exoskeleton=Exoskeleton.named("knee")), Transparent()).run(1)
    )
    est = AugmentedKalmanEstimator(model)
    h = 0.005
    est._matrices(h)
    a = rng.normal(size=(6, 6))
    p0 = a @ a.T + 0.1 * np.eye(6)
    x0, u, z, q_s = rng.normal(size=6), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    kf = KalmanFilter(dim_x=6, dim_z=3, dim_u=3)
    kf.F, kf.Q = est._f, est._q
    kf.B = est._b
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.x, kf.P = x0.copy(), p0.copy()
    kf.predict(u=u)
    kf.update(z, R=est._measurement_noise(q_s, h))
    x, p, gain = x0.copy(), p0.copy(), np.zeros((6, 3))
    augmented_kalman_step(
        model.constants, x, p, est._f, est._b, est._q, u, z, q_s, est._momentum_var(h), gain
    )
    np.testing.assert_allclose(x, kf.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p, kf.P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gain, kf.K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p, p.T, rtol=1e-12, atol=1e-15)


def test_tracker_kernels_equal_their_numpy_forms(noisy: SimulationResult) -> None:
    # The impedance tracker's per-tick work (regressors, the observer's response to them, the
    # H(q)^-1 weighting) compiled, against the NumPy it replaced, along a noisy swing.
    from controller.estimation.impedance_ls import PARAMETERS, PER_JOINT
    from controller.estimation.kernels import fill_regressors, observer_respond, weighted_rows

    model = leg_model(noisy)
    q, qd = noisy.q_measured_rad[0], noisy.qd_measured_rad_s[0]
    q_d = noisy.q_desired_rad[: q.shape[0]]
    pole = np.array([0.2, 0.05, 0.6])
    r_c, r_n = np.zeros((3, PARAMETERS)), np.zeros((3, PARAMETERS))
    x = np.zeros((3, PARAMETERS))
    rows, target = np.zeros((3, PARAMETERS)), np.zeros(3)
    rng = np.random.default_rng(1)
    for k in range(q.shape[0]):
        sub = 1 if k < q.shape[0] // 2 else 2
        fill_regressors(q_d[k], q[k], qd[k], sub, PER_JOINT, x)
        want = np.zeros((3, PARAMETERS))
        cols = np.arange(3) * PER_JOINT + 2 * (sub - 1)
        want[np.arange(3), cols] = q_d[k] - q[k]
        want[np.arange(3), cols + 1] = -qd[k]
        np.testing.assert_array_equal(x, want)
        observer_respond(r_c, x, pole)
        r_n += pole[:, None] * (x - r_n)
        np.testing.assert_allclose(r_c, r_n, rtol=1e-14, atol=1e-15)
        tau = rng.normal(0.0, 5.0, 3)
        assert weighted_rows(model.constants, q[k], r_c, tau, rows, target)
        weight = np.linalg.inv(model.inertia(q[k]))
        np.testing.assert_allclose(rows, weight @ r_c, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(target, weight @ tau, rtol=1e-12, atol=1e-12)
    assert not weighted_rows(model.constants, q[0], np.zeros((3, PARAMETERS)), tau, rows, target)
