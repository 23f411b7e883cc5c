"""Gait-lab analysis on synthetic trials with known answers (seed 002 §3.3).

* Angles: sinusoids whose strides are known (events at every heel strike), with an amplitude
  that changes from stride to stride, so the mean and SD of the strides kept say exactly
  which strides were discarded.
* Heel strikes from the hip: the packaged Falisse hip curve walked at a known stride time.
* EMG: white noise (seeded) modulated by a known burst, on a drifting DC offset, at 2 kHz;
  its envelope is known analytically: the mean of ``|σ n|`` is ``σ sqrt(2/π)``, and the
  forward-backward 2nd-order Butterworth at 2 Hz scales each harmonic ``f`` of the burst by
  ``1 / (1 + (f / 2)^4)`` without shifting it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from controller.analysis import (
    CYCLE_PCT,
    Profile,
    analyse,
    emg_envelope,
    heel_strikes_from_hip,
    load_experiment,
    moving_mean,
    normalise_to_max,
    resample_strides,
    select_strides,
)
from controller.analysis.emg import SEED_LOWPASS_HZ
from controller.phase.calibration import PhaseCalibration

STRIDE_S = 1.0
ANGLE_RATE_HZ = 100.0
EMG_RATE_HZ = 2000.0


def write_csv(path: Path, columns: Mapping[str, Sequence[float] | NDArray[np.float64]]) -> Path:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path


def write_events(path: Path, heel_strikes_s: Sequence[float], side: str = "r") -> Path:
    lines = ["side,event,time_s"]
    for t in heel_strikes_s:
        lines += [f"{side},heel_strike,{t:.9g}", f"{side},toe_off,{t + 0.6 * STRIDE_S:.9g}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def stepped_sine(t: NDArray[np.float64], amplitudes: Sequence[float]) -> NDArray[np.float64]:
    """``A_k sin(2π (t − k T) / T)`` in stride k: continuous at each heel strike ``k T``."""
    k = np.minimum((t // STRIDE_S).astype(int), len(amplitudes) - 1)
    return np.asarray(amplitudes)[k] * np.sin(2.0 * np.pi * t / STRIDE_S)


def toml_text(trials: Sequence[Mapping[str, object]], **top: object) -> str:
    def value(v: object) -> str:
        if isinstance(v, Mapping):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return str(v)

    lines = [f"{k} = {value(v)}" for k, v in top.items()]
    for trial in trials:
        lines.append("[[trial]]")
        lines += [f"{k} = {value(v)}" for k, v in trial.items()]
    return "\n".join(lines) + "\n"


def write_experiment(path: Path, trials: Sequence[Mapping[str, object]], **top: object) -> Path:
    path.write_text(toml_text(trials, **top))
    return path


# -- angles with known strides -------------------------------------------------------------------


def sine_trial(tmp_path: Path, amplitudes: Sequence[float], name: str = "walk") -> dict:
    """A trial of ``len(amplitudes)`` strides of 1 s at 100 Hz, heel strikes on the samples."""
    n = len(amplitudes)
    t = np.arange(round(n * STRIDE_S * ANGLE_RATE_HZ) + 1) / ANGLE_RATE_HZ
    hip = stepped_sine(t, amplitudes)
    knee = 35.0 - 25.0 * np.cos(2.0 * np.pi * t / STRIDE_S)
    write_csv(tmp_path / f"{name}.csv", {"time_s": t, "hip_deg": hip, "knee_deg": knee})
    write_events(tmp_path / f"{name}_events.csv", np.arange(n + 1) * STRIDE_S)
    return {
        "file": f"{name}.csv",
        "condition": name,
        "angles": {"hip": "hip_deg", "knee": "knee_deg"},
        "events_file": f"{name}_events.csv",
    }


def test_known_strides_give_the_exact_mean_sd_and_count_after_the_discard(
    tmp_path: Path,
) -> None:
    amplitudes = 10.0 + np.arange(30.0)  # stride k has amplitude 10 + k
    trial = sine_trial(tmp_path, amplitudes)
    result = analyse(
        load_experiment(write_experiment(tmp_path / "x.toml", [trial], discard_strides=3))
    )
    outcome = result.trials[0]
    assert outcome.strides_from == "events" and outcome.heel_strikes == 31
    assert (outcome.selection.found, outcome.selection.discarded) == (30, 6)
    cond = result.conditions["walk"]
    assert cond.strides == 24
    kept = amplitudes[3:27]
    hip = cond.profiles["hip"]
    shape = np.sin(2.0 * np.pi * CYCLE_PCT / 100.0)
    # every grid point is a sample: exact to rounding of the CSV (9 digits)
    assert hip.mean == pytest.approx(kept.mean() * shape, abs=1e-6)
    assert hip.sd == pytest.approx(kept.std(ddof=1) * np.abs(shape), abs=1e-6)
    assert hip.peak == pytest.approx(kept.mean(), abs=1e-6) and hip.peak_pct == 25.0
    assert hip.rom == pytest.approx(2.0 * kept.mean(), abs=1e-6)
    knee = cond.profiles["knee"]
    assert knee.peak == pytest.approx(60.0, abs=1e-6) and knee.peak_pct == 50.0
    assert knee.rom == pytest.approx(50.0, abs=1e-6) and knee.variability < 1e-6


def test_strides_between_samples_are_interpolated_within_the_stated_error() -> None:
    # stride 1.1 s at 100 Hz: the grid falls between samples; linear interpolation of a sine
    # errs by at most A (ω dt)² / 8 = 20 · 0.0571² / 8 = 0.0082°
    t = np.arange(0.0, 11.05, 0.01)
    y = 20.0 * np.sin(2.0 * np.pi * t / 1.1)
    sel = select_strides(np.arange(11) * 1.1, t[0], t[-1], discard=1)
    assert (sel.found, sel.discarded, sel.kept, sel.rejected) == (10, 2, 8, 0)
    cycles = resample_strides(t, y, sel.bounds_s)
    assert cycles == pytest.approx(
        np.tile(20.0 * np.sin(2 * np.pi * CYCLE_PCT / 100), (8, 1)), abs=0.0083
    )


def test_discard_and_stride_time_bounds() -> None:
    strikes = [0.0, 1.0, 2.0, 6.5, 7.5, 8.5, 9.5]  # 2.0 -> 6.5: a missed event, 4.5 s
    sel = select_strides(strikes, 0.0, 10.0, discard=1)
    assert (sel.found, sel.discarded, sel.rejected, sel.kept) == (6, 2, 1, 3)
    assert sel.bounds_s == ((1.0, 2.0), (6.5, 7.5), (7.5, 8.5))
    everything = select_strides(strikes, 0.0, 10.0, discard=3)
    assert (everything.kept, everything.discarded) == (0, 6)
    inside = select_strides(strikes, 0.5, 9.0, discard=0)  # heel strikes outside the recording
    assert inside.found == 4 and inside.bounds_s[0] == (1.0, 2.0)


def test_heel_strikes_from_the_hip_angle_count_the_known_strides() -> None:
    # the tracker's own calibration curve walked at 1.2 s, starting at 30 % of a stride: true
    # heel strikes at (k + 0.7) · 1.2 s; 20 of them inside 20.5 strides, so 19 strides
    calibration = PhaseCalibration.from_reference()  # the tracker's default: the population
    phase, hip_curve = calibration.phase, calibration.curve_deg
    stride_s = 1.2
    for rate_hz in (100.0, 1000.0):  # 1 kHz is thinned to 200 Hz for the tracker
        t = np.arange(0.0, 20.5 * stride_s, 1.0 / rate_hz)
        hip = np.interp((t / stride_s + 0.3) % 1.0, phase, hip_curve)
        strikes = np.array(heel_strikes_from_hip(t, hip))
        true = (np.arange(20) + 0.7) * stride_s
        assert strikes.size == 20
        # the tracker's heel strikes on its own calibration curve: within 0.5 % of the stride
        # (measured 0.03 % at 100 Hz, 0.02 % at 1 kHz)
        assert np.max(np.abs(strikes - true)) < 0.005 * stride_s
        sel = select_strides(strikes, t[0], t[-1], discard=2)
        assert (sel.found, sel.kept) == (19, 15)
        profile = Profile.of(resample_strides(t, hip, sel.bounds_s))
        assert profile.rom == pytest.approx(np.ptp(hip_curve), abs=0.5)
        assert profile.variability < 0.5


def test_profile_needs_strides_and_gives_no_sd_for_one() -> None:
    one = Profile.of(np.ones((1, 101)))
    assert one.strides == 1 and np.all(np.isnan(one.sd)) and math.isnan(one.variability)
    with pytest.raises(ValueError, match="at least one stride of 101"):
        Profile.of(np.ones((2, 100)))


# -- EMG envelope --------------------------------------------------------------------------------


def burst(pct: NDArray[np.float64]) -> NDArray[np.float64]:
    """A muscle burst at 60 % of the cycle on a low tonic level (periodic in ``pct``)."""
    d = (pct - 60.0 + 50.0) % 100.0 - 50.0
    return 0.2 + np.exp(-((d / 10.0) ** 2))


def expected_envelope(pct: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """``σ sqrt(2/π)`` times the burst filtered by ``1 / (1 + (f / 2 Hz)^4)`` per harmonic."""
    grid = np.arange(4000) / 40.0  # one cycle, 0.025 % steps
    coef = np.fft.rfft(burst(grid))
    f_hz = np.arange(coef.size) / STRIDE_S
    filtered = np.fft.irfft(coef / (1.0 + (f_hz / SEED_LOWPASS_HZ) ** 4), grid.size)
    return (
        sigma
        * math.sqrt(2.0 / math.pi)
        * np.interp(pct, np.r_[grid, 100.0], np.r_[filtered, filtered[0]])
    )


def emg_signal(duration_s: float, sigma: float, seed: int) -> tuple[NDArray, NDArray]:
    t = np.arange(round(duration_s * EMG_RATE_HZ) + 1) / EMG_RATE_HZ
    rng = np.random.default_rng(seed)
    dc = 3.0 + 0.5 * np.sin(2.0 * np.pi * 0.05 * t)  # an offset that drifts slowly
    pct = 100.0 * (t % STRIDE_S) / STRIDE_S
    return t, dc + sigma * burst(pct) * rng.standard_normal(t.size)


def test_the_envelope_reproduces_a_known_burst_in_size_and_timing() -> None:
    t, emg = emg_signal(44.0, sigma=0.5, seed=7)
    env = emg_envelope(emg, EMG_RATE_HZ, mean_window_s=1.0)
    sel = select_strides(np.arange(45) * STRIDE_S, t[0], t[-1], discard=2)  # 2 s filter edges
    assert sel.kept == 40
    profile = Profile.of(resample_strides(t, env, sel.bounds_s))
    want = expected_envelope(CYCLE_PCT, 0.5)
    # noise of the rectified carrier through the filter: about 3 % per sample, 0.5 % after
    # 40 strides; the tolerance is 2 % of the peak
    assert np.max(np.abs(profile.mean - want)) < 0.02 * want.max()
    assert profile.peak_pct == pytest.approx(CYCLE_PCT[np.argmax(want)], abs=1.0)  # no lag


def test_moving_mean_is_centred_and_shrinks_at_the_ends_like_matlab() -> None:
    x = np.random.default_rng(3).standard_normal(50)
    for window in (1, 4, 7):
        before, after = window // 2, (window - 1) // 2
        naive = [x[max(0, i - before) : i + after + 1].mean() for i in range(x.size)]
        assert moving_mean(x, window) == pytest.approx(naive, abs=1e-12)
    with pytest.raises(ValueError, match="window"):
        moving_mean(x, 0)


def test_normalise_to_max_divides_by_the_largest_value_of_any_trial() -> None:
    a, b = np.array([0.5, 2.0, 1.0]), np.array([4.0, 1.0])
    out = normalise_to_max({"TA": [a, b], "RF": [np.array([0.0, 0.25])]})
    assert out["TA"][0] == pytest.approx(a / 4.0) and out["TA"][1] == pytest.approx(b / 4.0)
    assert out["RF"][0] == pytest.approx([0.0, 1.0])
    with pytest.raises(ValueError, match=r"'GL'.*nowhere above zero"):
        normalise_to_max({"GL": [np.zeros(3)]})


def emg_trial(tmp_path: Path, name: str, sigma: float, seed: int, strides: int = 34) -> dict:
    """Angles at 100 Hz in one file, EMG at 2 kHz in another with its own clock, events."""
    t = np.arange(round(strides * STRIDE_S * ANGLE_RATE_HZ) + 1) / ANGLE_RATE_HZ
    write_csv(tmp_path / f"{name}.csv", {"t": t, "hip": stepped_sine(t, [20.0] * strides)})
    t_emg, emg = emg_signal(strides * STRIDE_S, sigma, seed)
    write_csv(tmp_path / f"{name}_emg.csv", {"time_s": t_emg, "ta_mv": emg})
    write_events(tmp_path / f"{name}_events.csv", np.arange(strides + 1) * STRIDE_S)
    return {
        "file": f"{name}.csv",
        "condition": name,
        "time_column": "t",
        "angles": {"hip": "hip"},
        "emg": {"TA": "ta_mv"},
        "emg_file": f"{name}_emg.csv",
        "emg_time_column": "time_s",
        "events_file": f"{name}_events.csv",
    }


def test_emg_at_its_own_rate_is_normalised_over_all_trials_and_compared(tmp_path: Path) -> None:
    quiet = emg_trial(tmp_path, "without", sigma=0.5, seed=1)
    loud = emg_trial(tmp_path, "with", sigma=1.0, seed=2)
    path = write_experiment(
        tmp_path / "x.toml", [quiet, loud], discard_strides=2, compare=["without", "with"]
    )
    result = analyse(load_experiment(path))
    a, b = (result.conditions[c].profiles["TA"] for c in ("without", "with"))
    assert result.conditions["with"].strides == 30
    want = expected_envelope(CYCLE_PCT, 1.0)
    # normalised to the loud trial's largest envelope value: the peak of its stride mean
    # is below 1 by the noise the maximum rides on (a few %)
    assert 0.9 < b.peak < 1.0
    assert a.peak / b.peak == pytest.approx(0.5, rel=0.03)
    assert b.mean / b.peak == pytest.approx(want / want.max(), abs=0.03)
    diff = result.differences["TA"]
    assert diff.diff == pytest.approx(b.mean - a.mean)
    # stride-to-stride SD is carrier noise, proportional to the amplitude
    assert diff.variability_ratio == pytest.approx(2.0, rel=0.15)
    hip = result.conditions["without"].profiles["hip"]
    assert hip.peak == pytest.approx(20.0, abs=1e-5)
