"""Patient stiffness and damping: the seed's four cases (seed 002 §5.1, Tables 2-5), the
recursive form, and the fit's bookkeeping. Every number is produced by running the code."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import Transparent
from controller.errors import ConfigError
from controller.estimation.impedance_ls import (
    ImpedanceEstimate,
    ImpedanceTracker,
    RecursiveLeastSquares,
    estimate_impedance,
    estimate_step_impedance,
    leg_model,
    regressors,
    torque_rms_error_nm,
)
from controller.estimation.observer import MomentumObserver
from controller.model.exoskeleton import Exoskeleton
from controller.sim.scenario import load_scenario
from controller.sim.simulator import Simulator
from controller.system.result import SimulationResult
from controller.types import StepRecord
from tests.paths import SCENARIOS

KNEE, ANKLE = 1, 2
K_TOL, B_TOL = 0.03, 0.08
"""The issue's targets at the default encoder noise: stiffness within 3 %, damping within 8 %."""


def _simulate(name: str, **overrides: object) -> SimulationResult:
    sc = load_scenario(SCENARIOS / name, overrides)
    return Simulator(sc.setup, sc.make_controller()).run(sc.steps)


@pytest.fixture(scope="module")
def tables() -> dict[int, SimulationResult]:
    """The seed's four cases as shipped: 20 steps each at the default noise (0.02 deg)."""
    return {t: _simulate(f"seed-table-{t}.toml") for t in (2, 3, 4, 5)}


@pytest.fixture(scope="module")
def estimates(tables: dict[int, SimulationResult]) -> dict[tuple[int, str], ImpedanceEstimate]:
    return {
        (t, kind): estimate_impedance(result, kind)
        for t, result in tables.items()
        for kind in ("observer", "augmented")
    }


def _truth(result: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    return (
        result.patient_stiffness_nm_per_rad.mean(axis=0),
        result.patient_damping_nms_per_rad.mean(axis=0),
    )


@pytest.mark.parametrize("kind", ["observer", "augmented"])
@pytest.mark.parametrize("table", [2, 3, 5])
def test_seed_tables_knee_and_ankle_within_target(
    table: int,
    kind: str,
    tables: dict[int, SimulationResult],
    estimates: dict[tuple[int, str], ImpedanceEstimate],
) -> None:
    """Tables 2, 3 and 5 (seed: 1-4 % on stiffness, 1-9 % on damping)."""
    k_true, b_true = _truth(tables[table])
    est = estimates[(table, kind)]
    for joint in (KNEE, ANKLE):
        np.testing.assert_allclose(est.mean_stiffness_nm_per_rad[joint], k_true[joint], rtol=K_TOL)
        np.testing.assert_allclose(est.mean_damping_nms_per_rad[joint], b_true[joint], rtol=B_TOL)


@pytest.mark.parametrize("kind", ["observer", "augmented"])
def test_seed_table_4_foot_drop_ankle_stiffness_near_zero(
    kind: str,
    tables: dict[int, SimulationResult],
    estimates: dict[tuple[int, str], ImpedanceEstimate],
) -> None:
    """Table 4 (seed: 0.014 and 0.012 N m/rad): below 1 N m/rad in magnitude."""
    k_true, b_true = _truth(tables[4])
    est = estimates[(4, kind)]
    assert np.all(k_true[ANKLE] == 0.0)
    assert np.all(np.abs(est.mean_stiffness_nm_per_rad[ANKLE]) < 1.0)
    np.testing.assert_allclose(est.mean_damping_nms_per_rad[ANKLE], b_true[ANKLE], rtol=B_TOL)


def test_the_seeds_filter_runs_the_same_cases(tables: dict[int, SimulationResult]) -> None:
    # The seed's filter differentiates the encoder noise (docs/reproducing-the-seed.md): it is far noisier than
    # ours, and its fit is correspondingly looser, but it is finite and of the right size.
    seed = estimate_impedance(tables[3], "kalman")
    ours = estimate_impedance(tables[3], "augmented")
    k_true, _ = _truth(tables[3])
    assert np.all(torque_rms_error_nm(tables[3], seed) > 5.0 * torque_rms_error_nm(tables[3], ours))
    np.testing.assert_allclose(seed.mean_stiffness_nm_per_rad[KNEE], k_true[KNEE], rtol=0.5)


def test_live_estimate_converges_during_the_session(
    tables: dict[int, SimulationResult], estimates: dict[tuple[int, str], ImpedanceEstimate]
) -> None:
    """The recursive fit remembers about 1 / (1 - 0.995) = 200 samples, under two steps, so
    it carries roughly sqrt(10) times the noise of the 20-step mean: 10 % / 20 % here."""
    k_true, b_true = _truth(tables[3])
    est = estimates[(3, "augmented")]
    for joint in (KNEE, ANKLE):
        np.testing.assert_allclose(
            est.live_stiffness_nm_per_rad[-1, joint], k_true[joint], rtol=0.1
        )
        np.testing.assert_allclose(est.live_damping_nms_per_rad[-1, joint], b_true[joint], rtol=0.2)
    # Before the first step the recursive estimate knew nothing; after it, it is close.
    assert np.all(np.abs(est.live_stiffness_nm_per_rad[0, KNEE] / k_true[KNEE] - 1.0) < 0.2)


def test_per_step_estimates_follow_the_patients_draws() -> None:
    """The default session: a moderately impaired patient whose knee stiffness is drawn anew
    each step (80-150 / 50-70 N m/rad) while the robot assists. Per step the knee's estimate
    spreads 3-4 % around the truth (measured); 6 % bounds it."""
    result = _simulate("default.toml", steps=20)
    est = estimate_impedance(result)
    k_true = result.patient_stiffness_nm_per_rad[:, KNEE]
    k_est = est.stiffness_nm_per_rad[:, KNEE]
    for p in range(2):
        assert np.corrcoef(k_est[:, p], k_true[:, p])[0, 1] > 0.9
        assert np.sqrt(np.mean((k_est[:, p] / k_true[:, p] - 1.0) ** 2)) < 0.06


def test_transients_are_left_out_and_short_sub_phases_get_no_estimate(
    tables: dict[int, SimulationResult],
) -> None:
    result = tables[3]
    dt = result.setup.dt_s
    est = estimate_impedance(result, "observer", transient_s=0.02)
    switch = int(np.argmax(result.subphase == 2))
    first = int(np.ceil(0.02 / dt - 1e-9))
    assert not est.used[:, :first].any() and est.used[:, first].all()
    assert not est.used[:, switch : switch + first].any() and est.used[:, switch + first].all()
    assert not est.used[:, -1].any()  # the last sample is never reached before heel strike
    # Sub-phase 1 lasts 170 ms: a 200 ms transient leaves nothing of it to fit.
    long = estimate_impedance(result, "observer", transient_s=0.2)
    assert np.all(np.isnan(long.stiffness_nm_per_rad[:, :, 0]))
    assert np.all(np.isfinite(long.stiffness_nm_per_rad[:, :, 1]))


def test_recursive_least_squares_without_forgetting_is_the_batch_solution(
    rng: np.random.Generator,
) -> None:
    theta = rng.normal(size=5)
    rows = rng.normal(size=(300, 3, 5))
    y = rows @ theta + 0.1 * rng.normal(size=(300, 3))
    rls = RecursiveLeastSquares(n_params=5, forgetting=1.0, initial_variance=1e8)
    for a, b in zip(rows, y, strict=True):
        rls.update(a, b)
    batch, *_ = np.linalg.lstsq(rows.reshape(-1, 5), y.reshape(-1), rcond=None)
    np.testing.assert_allclose(rls.theta, batch, rtol=1e-6, atol=1e-8)


def test_forgetting_tracks_a_change_that_plain_least_squares_averages(
    rng: np.random.Generator,
) -> None:
    before, after = np.array([120.0, 5.0]), np.array([80.0, 4.0])
    tracking = RecursiveLeastSquares(n_params=2, forgetting=0.98)
    plain = RecursiveLeastSquares(n_params=2, forgetting=1.0)
    for k in range(600):
        a = rng.normal(size=(1, 2)) * [0.1, 2.0]
        y = a @ (before if k < 300 else after)
        tracking.update(a, y)
        plain.update(a, y)
    # The old samples still weigh 0.98^300 = 0.2 % of the new ones.
    np.testing.assert_allclose(tracking.theta, after, rtol=5e-3)
    assert abs(plain.theta[0] - 100.0) < 10.0  # half the samples from each: about the middle


def test_bad_fit_parameters_name_the_field(
    tables: dict[int, SimulationResult],
) -> None:
    with pytest.raises(ConfigError, match=r"forgetting = 0\.2: allowed range is 0\.5-1"):
        RecursiveLeastSquares(forgetting=0.2)
    with pytest.raises(ConfigError, match=r"transient_s = 2\.0: allowed range is 0-1 s"):
        ImpedanceTracker(MomentumObserver(leg_model(tables[2])), transient_s=2.0)
    with pytest.raises(ConfigError, match="min_samples = 1: allowed range is 2-10000"):
        estimate_impedance(tables[2], min_samples=1)
    with pytest.raises(ConfigError, match="subphase = 3: allowed values are 1, 2"):
        regressors(np.zeros(3), np.zeros(3), np.zeros(3), 3)
    with pytest.raises(ConfigError, match="allowed values are observer, kalman, augmented"):
        estimate_impedance(tables[2], "oracle")


class _Recorder(Transparent):
    """Zero torque, keeping the step records the simulator hands to learning controllers."""

    def __init__(self) -> None:
        self.records: list[StepRecord] = []

    def end_step(self, record: StepRecord) -> None:
        self.records.append(record)


def test_one_step_estimate_is_the_sessions_fit_of_that_step() -> None:
    sc = load_scenario(SCENARIOS / "seed-table-3.toml", {"steps": 3})
    recorder = _Recorder()
    result = Simulator(sc.setup, recorder).run(sc.steps)
    session = estimate_impedance(result, "observer")
    model = leg_model(result)
    for s, record in enumerate(recorder.records):
        step = estimate_step_impedance(record, model, sc.setup.exoskeleton, estimator="observer")
        np.testing.assert_allclose(step.stiffness_nm_per_rad, session.stiffness_nm_per_rad[s])
        np.testing.assert_allclose(step.damping_nms_per_rad, session.damping_nms_per_rad[s])
    # An absent joint has no encoder: no estimate for it.
    hip = Exoskeleton.named("knee-ankle")
    step = estimate_step_impedance(recorder.records[0], model, hip, estimator="observer")
    assert np.all(np.isnan(step.stiffness_nm_per_rad[0]))
    assert np.all(np.isfinite(step.stiffness_nm_per_rad[1:]))
