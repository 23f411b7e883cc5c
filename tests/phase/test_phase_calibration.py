"""The phase calibration: the reference portrait, its reversal in time, and a walker's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.model.gait import (
    HIP_CURVE_DATASETS,
    GaitReference,
    load_normative_cycle,
    reference_hip_curve,
)
from controller.phase.calibration import PRIOR_STRIDE_TIME_S, PhaseCalibration
from controller.phase.estimation import GaitPhaseEstimator
from controller.phase.tracking import track_phase
from controller.phase.trials import compare_events
from tests.walks import hip_walk


def _reference_walk(dataset: str, stride_s: float, seconds: float, seed: int = 0):
    """(t, hip_deg, true phase): the reference curve, strides ±3 %, noise 0.2°, 100 Hz."""
    rng = np.random.default_rng(seed)
    ref = GaitReference.from_dataset(
        dataset, stride_time_s=load_normative_cycle(dataset).stride_time_s
    )
    periods = stride_s * (1.0 + 0.03 * rng.uniform(-1.0, 1.0, int(seconds / stride_s) + 2))
    strikes = np.concatenate([[0.0], np.cumsum(periods)])
    t = np.arange(0.0, seconds, 0.01)
    k = np.searchsorted(strikes, t, side="right") - 1
    phase = (t - strikes[k]) / periods[k]
    hip = ref.clinical_deg(phase)[:, 0] + rng.normal(0.0, 0.2, t.size)
    return t, hip, phase, strikes


def test_calibration_offset_is_the_reference_portrait_angle_at_heel_strike() -> None:
    cal = PhaseCalibration.from_reference("falisse2019")
    ref = GaitReference.from_dataset("falisse2019", stride_time_s=cal.stride_time_s)
    hip = ref.clinical_deg(np.linspace(0.0, 1.0, 2001))[:, 0]
    center = 0.5 * (hip.max() + hip.min())
    sample = ref.sample(0.0)
    hip0 = math.degrees(sample.q_rad[0] + math.pi / 2)
    rate0 = math.degrees(sample.qd_rad_s[0])
    expected = math.atan2(-rate0 / (2 * math.pi / cal.stride_time_s), hip0 - center)
    assert cal.offset_rad == pytest.approx(expected, abs=1e-3)
    assert cal.center_deg == pytest.approx(center, abs=0.05)
    assert np.all(np.diff(cal.psi_rad) >= 0.0)  # the map never runs backwards
    assert cal.psi_rad[-1] - cal.psi_rad[0] == pytest.approx(2 * math.pi)
    assert cal.phase_of(cal.offset_rad) == 0.0
    # Round trip where the portrait is reliable.
    for p in (0.2, 0.4, 0.55, 0.7, 0.8):
        assert cal.phase_of(float(np.interp(p, cal.phase, cal.psi_rad))) == pytest.approx(
            p, abs=0.005
        )
        assert 0.0 <= cal.confidence(p) <= 1.0
    with pytest.raises(ConfigError, match=r"gait\.dataset"):
        PhaseCalibration.from_reference("winter1991")


def test_the_afo_offset_is_the_reference_fundamentals_phase() -> None:
    cal = PhaseCalibration.from_reference()
    p = cal.phase[:-1]
    fundamental = cal.harmonics_deg[0] * np.sin(2 * math.pi * p + cal.fundamental_offset_rad)
    residual = cal.curve_deg[:-1] - cal.mean_deg - fundamental
    # What is left has no first harmonic.
    assert abs(np.mean(residual * np.sin(2 * math.pi * p))) < 1e-9
    assert abs(np.mean(residual * np.cos(2 * math.pi * p))) < 1e-9


def test_reversed_is_the_walk_played_backwards() -> None:
    cal = PhaseCalibration.from_reference("falisse2019")
    rev = cal.reversed()
    assert rev.dataset == "falisse2019-reversed" and rev.reversed().dataset == "falisse2019"
    assert rev.curve_deg == pytest.approx(cal.curve_deg[::-1])
    assert rev.reversed().psi_rad == pytest.approx(cal.psi_rad)
    # Backwards the portrait turns the other way: ψ → −ψ at phase 1 − p.
    for p in (0.2, 0.4, 0.55, 0.7, 0.8):
        psi = float(np.interp(p, cal.phase, cal.psi_rad))
        assert rev.phase_of(-psi) == pytest.approx(1.0 - p, abs=0.005)
    # sin(2π p + ψ1) at 1 − p is sin(2π p + π − ψ1).
    shift = (rev.fundamental_offset_rad - (math.pi - cal.fundamental_offset_rad)) % (2 * math.pi)
    assert min(shift, 2 * math.pi - shift) < 1e-9


def test_the_live_estimator_runs_backwards_with_the_reversed_calibration() -> None:
    """On Falisse's curve played backwards, the reversed phase wraps at the heel strikes:
    after its warm-up all within 1.5 % of the stride (measured ≤ 0.72 %)."""
    t, hip, _, strikes = _reference_walk("falisse2019", 1.11, 8.0)
    falisse = PhaseCalibration.from_reference("falisse2019")
    est = GaitPhaseEstimator(0.01, calibration=falisse.reversed())
    t_back = t[-1] - t[::-1]
    for ti, yi in zip(t_back, hip[::-1], strict=True):
        est.update(float(ti), float(yi))
    truth = np.sort(t[-1] - strikes[(strikes > 0.0) & (strikes < t[-1])])
    errors = compare_events(est.heel_strikes_s, truth, 1.11).errors_pct
    settled = [e for e, s in zip(errors, truth, strict=True) if s > 2 * 1.11]
    assert settled and all(e is not None and abs(e) < 1.5 for e in settled)


def test_from_walk_recovers_the_walkers_own_curve() -> None:
    """Dorschky's curve with its true phase: the fit is within 0.3° of the reference curve
    (noise 0.2°, strides ±3 %; measured 0.09°) and its portrait offset within 0.02 rad of
    Dorschky's own (measured 0.012 rad)."""
    _, hip, phase, _ = _reference_walk("dorschky2019", 1.2, 6.0, seed=3)
    own = PhaseCalibration.from_walk(phase, hip, 1.2, name="P01")
    reference = PhaseCalibration.from_reference("dorschky2019")
    assert own.dataset == "P01"
    assert np.max(np.abs(own.curve_deg - reference.curve_deg)) < 0.3
    assert own.offset_rad == pytest.approx(reference.offset_rad, abs=0.02)
    with pytest.raises(DataError, match="tenth of the cycle"):
        PhaseCalibration.from_walk(phase[phase < 0.5], hip[phase < 0.5], 1.2)
    with pytest.raises(ConfigError, match="harmonics"):
        PhaseCalibration.from_walk(phase, hip, 1.2, harmonics=0)


def test_the_default_calibration_is_the_population_of_every_reference_subject() -> None:
    """Hip curves averaged in phase; the stride-time prior is the mean of the subjects that
    give one (Falisse 1.11 s, Dorschky 1.2135 s; the OpenSim cycle has none)."""
    cal = PhaseCalibration.from_reference()
    assert cal.dataset == "+".join(HIP_CURVE_DATASETS)
    assert cal.stride_time_s == pytest.approx(0.5 * (1.11 + 1.2135))
    curves = [reference_hip_curve(name).hip_deg for name in HIP_CURVE_DATASETS]
    assert cal.curve_deg == pytest.approx(np.mean(curves, axis=0))
    alone = PhaseCalibration.from_reference("opensim-normal-gait")
    assert alone.stride_time_s == PRIOR_STRIDE_TIME_S
    with pytest.raises(ConfigError, match="name at least one of"):
        PhaseCalibration.from_reference(())


def _loso_biases(walker: str, calibrations: dict[str, PhaseCalibration]) -> dict[str, list]:
    """Offline heel-strike errors (% of stride) on walks of ``walker``'s curve: two cadences
    (100 Hz, 8 strides; 60 Hz, 3 strides) from four starting phases, per calibration."""
    errors: dict[str, list] = {name: [] for name in calibrations}
    for stride_s, dt_s, strides in ((1.1, 0.01, 8), (1.25, 1 / 60, 3)):
        for start in (0.0, 0.3, 0.6, 0.9):
            walk = hip_walk(walker, stride_s, strides, dt_s, seed=1, start=start)
            truth = walk.heel_strikes_s[:-1]
            for name, cal in calibrations.items():
                detected = track_phase(walk.t_s, walk.hip_deg, calibration=cal).heel_strikes_s
                found = compare_events(detected, truth, stride_s).errors_pct
                assert all(e is not None for e in found), (walker, name, stride_s, start)
                errors[name] += found
    return errors


@pytest.mark.parametrize("walker", HIP_CURVE_DATASETS)
def test_leave_one_subject_out_the_population_hedges(walker: str) -> None:
    """Why the default is a population: a walker with one reference subject's hip, the
    calibration built from the other two, alone or averaged. Offline, every heel strike is
    found within 6 % of the stride (measured worst 5.3 %, Falisse's curve, on the heel
    strike a tenth of a stride into a recording), and the averaged pair's mean bias lies
    between those of its two subjects alone (measured: Falisse walker +0.53 / +1.20 → +0.82;
    Dorschky −1.36 / −0.69 → −0.97; OpenSim −1.41 / −1.07 → −1.38 %)."""
    first, second = (name for name in HIP_CURVE_DATASETS if name != walker)
    calibrations = {
        "first": PhaseCalibration.from_reference(first),
        "second": PhaseCalibration.from_reference(second),
        "pair": PhaseCalibration.from_reference((first, second)),
    }
    errors = _loso_biases(walker, calibrations)
    assert max(abs(e) for found in errors.values() for e in found) < 6.0
    bias = {name: float(np.mean(found)) for name, found in errors.items()}
    low, high = sorted((bias["first"], bias["second"]))
    assert low - 0.05 <= bias["pair"] <= high + 0.05, bias
