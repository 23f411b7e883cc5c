"""Tests of the gait reference: fit quality, smoothness, timing, sub-phases, validation."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.model.conventions import clinical_deg_to_model_rad
from controller.model.gait import (
    DATASETS,
    DEFAULT_DATASET,
    HIP_CURVE_DATASETS,
    GaitReference,
    NormativeCycle,
    load_normative_cycle,
    reference_hip_curve,
    stride_time_from_speed,
)

FIT_RMS_TOLERANCE_DEG = 1.0
"""At 8 harmonics the fit must reproduce each joint's mean curve within this RMS."""


@pytest.fixture(scope="module", params=DATASETS)
def dataset(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def cycle(dataset: str) -> NormativeCycle:
    return load_normative_cycle(dataset)


@pytest.fixture(scope="module")
def reference(dataset: str) -> GaitReference:
    return GaitReference.from_dataset(dataset, speed_kmh=1.9, harmonics=8)


def fit_rms_deg(reference: GaitReference, cycle: NormativeCycle) -> np.ndarray:
    """RMS over the cycle, per joint, of fit minus data mean, degrees."""
    error = reference.clinical_deg(cycle.phase) - cycle.angles_deg
    return np.sqrt(np.mean(error**2, axis=0))


# --- data ------------------------------------------------------------------------------------


def test_cycle_has_consistent_shapes_and_readme_walking(cycle: NormativeCycle) -> None:
    n = cycle.phase.size
    assert n == 100
    assert cycle.angles_deg.shape == cycle.angles_sd_deg.shape == (n, 3)
    assert cycle.phase[0] == 0.0 and cycle.phase[-1] < 1.0
    assert np.all(cycle.angles_sd_deg >= 0.0)
    expected = {"falisse2019": (1.24, 1.11), "dorschky2019": (1.29, 1.2135)}
    assert (cycle.speed_m_s, cycle.stride_time_s) == pytest.approx(expected[cycle.dataset])


def test_grf_units_as_in_file(cycle: NormativeCycle) -> None:
    # Body-weight normalised: the stance peak is about 1.1 BW, i.e. about 110 %BW.
    peak = cycle.vertical_grf.max()
    scale = {"BW": 1.0, "%BW": 100.0}[cycle.vertical_grf_unit]
    assert 0.9 * scale < peak < 1.4 * scale


def test_inconsistent_cycle_is_a_data_error() -> None:
    good = load_normative_cycle()
    with pytest.raises(DataError):
        NormativeCycle(
            dataset="bad",
            phase=good.phase,
            angles_deg=good.angles_deg[:-1],
            angles_sd_deg=good.angles_sd_deg,
            vertical_grf=good.vertical_grf,
            speed_m_s=1.0,
            stride_time_s=1.0,
        )
    with pytest.raises(DataError):
        NormativeCycle(
            dataset="bad",
            phase=good.phase[::-1].copy(),
            angles_deg=good.angles_deg,
            angles_sd_deg=good.angles_sd_deg,
            vertical_grf=good.vertical_grf,
            speed_m_s=1.0,
            stride_time_s=1.0,
        )


def test_notice_ships_with_the_data() -> None:
    data = resources.files("controller").joinpath("data")
    notice = data.joinpath("NOTICE.md").read_text("utf-8")
    assert "MIT" in notice and "Permission is hereby granted" in notice
    assert "Apache License, Version 2.0" in notice
    for dataset in DATASETS:
        assert dataset[:-4].lower() in notice.lower()  # falisse, dorschky
    for entry in data.iterdir():
        if entry.name.endswith(".csv"):
            assert entry.name in notice


# --- hip curves of every reference subject (the phase calibration's data) -------------------


@pytest.mark.parametrize("name", HIP_CURVE_DATASETS)
def test_hip_curve_fits_the_file_and_its_slope_is_its_derivative(name: str) -> None:
    """Each subject's hip curve reproduces the packaged samples within 1° RMS (the gait fit's
    tolerance) and its slope is the curve's derivative in phase (central differences)."""
    curve = reference_hip_curve(name)
    assert curve.phase[0] == 0.0 and curve.phase[-1] == 1.0
    assert curve.hip_deg[0] == pytest.approx(curve.hip_deg[-1])  # closed and periodic
    if name in DATASETS:
        cycle = load_normative_cycle(name)
        raw_phase, raw_hip = cycle.phase, cycle.angles_deg[:, 0]
        assert curve.stride_time_s == cycle.stride_time_s
    else:  # angles only: read the file itself
        text = resources.files("controller").joinpath("data", "opensim_normal_gait_tutorial4.csv")
        rows = np.loadtxt(text.open(), delimiter=",", skiprows=1)
        raw_phase, raw_hip = rows[:, 0] / 100.0, rows[:, 1]
        assert curve.stride_time_s is None
    fitted = np.interp(raw_phase, curve.phase, curve.hip_deg)
    assert np.sqrt(np.mean((fitted - raw_hip) ** 2)) < FIT_RMS_TOLERANCE_DEG
    h = curve.phase[1]
    central = (curve.hip_deg[2:] - curve.hip_deg[:-2]) / (2 * h)
    assert np.max(np.abs(central - curve.slope_deg[1:-1])) < 1e-3 * np.max(np.abs(central))


def test_hip_curve_agrees_with_the_trajectory_fit() -> None:
    """For a dataset with trajectories it is the same fit as :class:`GaitReference`'s."""
    curve = reference_hip_curve("dorschky2019")
    ref = GaitReference.from_dataset("dorschky2019", stride_time_s=1.2135)
    assert curve.hip_deg == pytest.approx(ref.clinical_deg(curve.phase)[:, 0], abs=1e-9)


def test_unknown_hip_curve_lists_every_subject() -> None:
    with pytest.raises(ConfigError, match=r"gait\.dataset .*opensim-normal-gait"):
        reference_hip_curve("winter1991")


# --- Fourier fit ------------------------------------------------------------------------------


def test_fit_reproduces_the_mean(reference: GaitReference, cycle: NormativeCycle) -> None:
    assert np.all(fit_rms_deg(reference, cycle) < FIT_RMS_TOLERANCE_DEG)


def test_fit_error_falls_with_harmonics(dataset: str, cycle: NormativeCycle) -> None:
    rms = [
        fit_rms_deg(GaitReference.from_dataset(dataset, harmonics=h), cycle).max()
        for h in (1, 2, 4, 8, 16)
    ]
    assert np.all(np.diff(rms) < 0.0), rms


def test_periodic_in_value_and_velocity(reference: GaitReference) -> None:
    h = 1e-7
    q, qd, _ = reference.sample_many([1.0 - h, 0.0, h])
    # Across the seam the curve moves by about velocity * time, no jump.
    step_s = h * reference.stride_time_s
    np.testing.assert_allclose(q[2] - q[0], 2.0 * step_s * qd[1], atol=1e-9)
    np.testing.assert_allclose(qd[0], qd[2], atol=1e-4)
    np.testing.assert_allclose(reference.clinical_deg(1.25), reference.clinical_deg(0.25))
    np.testing.assert_allclose(reference.clinical_deg(-0.75), reference.clinical_deg(0.25))


def test_derivatives_match_finite_differences(reference: GaitReference) -> None:
    phase = np.linspace(0.0, 1.0, 401)
    h = 1e-5
    q_minus, qd_minus, _ = reference.sample_many(phase - h)
    _, qd, qdd = reference.sample_many(phase)
    q_plus, qd_plus, _ = reference.sample_many(phase + h)
    dt_s = 2.0 * h * reference.stride_time_s
    np.testing.assert_allclose((q_plus - q_minus) / dt_s, qd, atol=1e-6 * np.abs(qd).max())
    np.testing.assert_allclose((qd_plus - qd_minus) / dt_s, qdd, atol=1e-5 * np.abs(qdd).max())


def test_velocity_scales_with_stride_time(dataset: str) -> None:
    slow = GaitReference.from_dataset(dataset, stride_time_s=2.0)
    fast = GaitReference.from_dataset(dataset, stride_time_s=1.0)
    phase = np.linspace(0.0, 1.0, 50, endpoint=False)
    q_slow, qd_slow, qdd_slow = slow.sample_many(phase)
    q_fast, qd_fast, qdd_fast = fast.sample_many(phase)
    np.testing.assert_allclose(q_slow, q_fast)
    np.testing.assert_allclose(2.0 * qd_slow, qd_fast)
    np.testing.assert_allclose(4.0 * qdd_slow, qdd_fast)


def test_sample_agrees_with_sample_many(reference: GaitReference) -> None:
    phases = np.random.default_rng(20240613).uniform(-2.0, 3.0, size=25)
    q, qd, qdd = reference.sample_many(phases)
    for i, phase in enumerate(phases):
        s = reference.sample(float(phase))
        assert 0.0 <= s.phase < 1.0
        assert s.phase == pytest.approx(phase % 1.0)
        assert s.subphase == reference.subphase(float(phase))
        np.testing.assert_allclose(s.q_rad, q[i], atol=1e-12)
        np.testing.assert_allclose(s.qd_rad_s, qd[i], atol=1e-10)
        np.testing.assert_allclose(s.qdd_rad_s2, qdd[i], atol=1e-8)


def test_model_convention(reference: GaitReference) -> None:
    phase = np.linspace(0.0, 1.0, 20, endpoint=False)
    q, _, _ = reference.sample_many(phase)
    np.testing.assert_allclose(q, clinical_deg_to_model_rad(reference.clinical_deg(phase)))


@pytest.mark.parametrize(
    ("joint", "low_deg", "high_deg"),
    [(0, -17.5, 27.5), (1, 11.5, 66.2), (2, -18.6, 14.2)],
)
def test_falisse_extremes_match_readme(joint: int, low_deg: float, high_deg: float) -> None:
    curve = GaitReference.from_dataset("falisse2019").clinical_deg(np.linspace(0, 1, 2001))
    assert curve[:, joint].min() == pytest.approx(low_deg, abs=2.0)
    assert curve[:, joint].max() == pytest.approx(high_deg, abs=2.0)


def test_falisse_knee_peak_in_swing() -> None:
    phase = np.linspace(0.0, 1.0, 2001, endpoint=False)
    knee = GaitReference.from_dataset("falisse2019").clinical_deg(phase)[:, 1]
    assert knee.max() == pytest.approx(66.0, abs=2.0)
    assert phase[np.argmax(knee)] == pytest.approx(0.75, abs=0.03)


# --- events and sub-phases ----------------------------------------------------------------------


def test_toe_off_matches_crude_grf_check(reference: GaitReference, cycle: NormativeCycle) -> None:
    assert 0.60 <= reference.toe_off_phase <= 0.68
    grf = cycle.vertical_grf
    peak = int(np.argmax(grf))
    first_below = peak + int(np.argmax(grf[peak:] < 0.02 * grf[peak]))
    assert cycle.phase[first_below - 1] < reference.toe_off_phase <= cycle.phase[first_below]


def test_split_is_where_swing_hip_meets_stance_hip(
    reference: GaitReference, cycle: NormativeCycle
) -> None:
    split = reference.subphase_split_phase
    assert reference.toe_off_phase < split < 1.0
    hip = cycle.angles_deg[:, 0]

    def data_hip(phase: float) -> float:
        return float(np.interp(phase, cycle.phase, hip, period=1.0))

    assert data_hip(split) == pytest.approx(data_hip(split - 0.5), abs=1e-9)
    # The swing hip is behind the stance hip before the split and ahead after it.
    assert data_hip(split - 0.02) < data_hip(split - 0.52)
    assert data_hip(split + 0.02) > data_hip(split - 0.48)
    # And the smooth fit agrees within its own accuracy.
    fit_hip = reference.clinical_deg(np.array([split, split - 0.5]))[:, 0]
    assert fit_hip[0] == pytest.approx(fit_hip[1], abs=2.0 * FIT_RMS_TOLERANCE_DEG)


def test_subphase_sequence(reference: GaitReference) -> None:
    toe_off, split = reference.toe_off_phase, reference.subphase_split_phase
    phase = np.linspace(0.0, 2.0, 2000, endpoint=False)
    labels = np.array([reference.subphase(p) for p in phase])
    assert reference.subphase(toe_off - 1e-6) == 0
    assert reference.subphase(toe_off) == 1
    assert reference.subphase(split - 1e-6) == 1
    assert reference.subphase(split) == 2
    assert reference.subphase(1.0) == 0
    # Over two cycles the labels run 0 -> 1 -> 2 -> 0 -> 1 -> 2 and nothing else.
    changes = labels[np.flatnonzero(np.diff(labels)) + 1]
    assert changes.tolist() == [1, 2, 0, 1, 2]


def test_swing_timing(reference: GaitReference) -> None:
    swing_s = reference.swing_duration_s
    assert swing_s == pytest.approx((1.0 - reference.toe_off_phase) * reference.stride_time_s)
    assert reference.phase_at_time_in_swing(0.0) == pytest.approx(reference.toe_off_phase)
    mid = reference.phase_at_time_in_swing(0.5 * swing_s)
    assert mid == pytest.approx(0.5 * (1.0 + reference.toe_off_phase))
    assert reference.subphase(reference.phase_at_time_in_swing(0.999 * swing_s)) == 2
    assert reference.phase_at_time_in_swing(swing_s + 1e-9) < 0.01


# --- timing from speed --------------------------------------------------------------------------


def test_stride_time_falls_with_speed(cycle: NormativeCycle) -> None:
    times = [stride_time_from_speed(v, cycle) for v in (1.9, 2.5, 3.3)]
    assert times[0] > times[1] > times[2] > cycle.stride_time_s
    own = stride_time_from_speed(cycle.speed_m_s * 3.6, cycle)
    assert own == pytest.approx(cycle.stride_time_s)
    # Stride length grows as sqrt(speed): doubling the speed lengthens it by sqrt(2).
    length_1, length_2 = (v / 3.6 * stride_time_from_speed(v, cycle) for v in (1.5, 3.0))
    assert length_2 / length_1 == pytest.approx(np.sqrt(2.0))


def test_reference_uses_speed_or_override(dataset: str, cycle: NormativeCycle) -> None:
    at_speed = GaitReference.from_dataset(dataset, speed_kmh=2.5)
    assert at_speed.stride_time_s == pytest.approx(stride_time_from_speed(2.5, cycle))
    assert GaitReference.from_dataset(dataset, stride_time_s=1.4).stride_time_s == 1.4


# --- validation ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"speed_kmh": 0.4}, "gait.speed_kmh"),
        ({"speed_kmh": 6.5}, "gait.speed_kmh"),
        ({"speed_kmh": float("nan")}, "gait.speed_kmh"),
        ({"speed_kmh": 7.0, "stride_time_s": 1.2}, "gait.speed_kmh"),
        ({"harmonics": 0}, "gait.harmonics"),
        ({"harmonics": 26}, "gait.harmonics"),
        ({"harmonics": 8.5}, "gait.harmonics"),
        ({"stride_time_s": 0.5}, "gait.stride_time_s"),
        ({"stride_time_s": 3.5}, "gait.stride_time_s"),
        ({"dataset": "winter1991"}, "gait.dataset"),
    ],
)
def test_bad_parameters_raise_config_error(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        GaitReference.from_dataset(**kwargs)


def test_unknown_dataset_lists_the_choices() -> None:
    with pytest.raises(ConfigError) as err:
        load_normative_cycle("nope")
    assert all(name in str(err.value) for name in DATASETS)
    assert DEFAULT_DATASET in DATASETS


def test_stride_time_from_speed_names_the_field() -> None:
    with pytest.raises(ConfigError, match=r"gait\.speed_kmh.*0\.5\.\.6"):
        stride_time_from_speed(0.2, load_normative_cycle())
