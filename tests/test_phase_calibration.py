"""The phase calibration: the reference portrait, its reversal in time, and a walker's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.gait import GaitReference, load_normative_cycle
from controller.phase_calibration import PhaseCalibration
from controller.phase_estimation import GaitPhaseEstimator
from controller.trials import compare_events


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
    cal = PhaseCalibration.from_reference()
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
    est = GaitPhaseEstimator(0.01, calibration=PhaseCalibration.from_reference().reversed())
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
