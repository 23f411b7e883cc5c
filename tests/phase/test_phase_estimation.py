"""Gait phase from the hip: the live estimator, the offline analysis, the AFO baseline, and the
holdout trials.

The estimator is calibrated from the packaged reference data only, and the offline analysis
was designed on synthetic walks built from them; the holdout trials in
``../shared/data/holdout`` are used here to *check* both, never to tune them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.model.gait import GaitReference
from controller.phase.afo import AdaptiveFrequencyOscillator, AfoState
from controller.phase.calibration import PhaseCalibration
from controller.phase.estimation import GaitPhaseEstimator, WarmStart
from controller.phase.events import heel_strikes_of
from controller.phase.tracking import track_phase
from controller.phase.trials import compare_events, read_trial
from tests.paths import HOLDOUT
from tests.walks import hip_walk

FALISSE_STRIDE_S = 1.11  # the data README: stride time of Falisse subject 1
FALISSE = PhaseCalibration.from_reference("falisse2019")  # one subject: the synthetic tests


def _walk(
    *args: Any, with_end: bool = False, **kwargs: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A synthetic walk (:func:`tests.walks.hip_walk`, same arguments): (t, hip_deg, true
    heel-strike times); the heel strike that ends the walk, less than a sample after the
    last one, only ``with_end``."""
    walk = hip_walk(*args, **kwargs)
    strikes = walk.heel_strikes_s if with_end else walk.heel_strikes_s[:-1]
    return walk.t_s, walk.hip_deg, strikes


def _errors_pct(detected, truth, stride_s: float) -> list[float | None]:
    return list(compare_events(detected, truth, stride_s).errors_pct)


# -- the live estimator on synthetic walks from the reference data ------------------------------


def test_on_the_calibration_subject_phase_cadence_and_heel_strikes_are_accurate() -> None:
    t, hip, strikes = _walk("falisse2019", 1.11, offset_deg=-10.0)  # offset: another sensor
    track = track_phase(t, hip, mode="live", calibration=FALISSE)
    errors = _errors_pct(track.heel_strikes_s, strikes, 1.11)
    assert all(e is not None for e in errors)
    assert abs(errors[0]) < 3.0  # the first stride learns the cadence (measured 2.1 %)
    assert max(abs(e) for e in errors[1:]) < 1.5  # measured: within 0.9 %
    steady = t > 2 * 1.11
    assert np.all(np.abs(track.stride_time_s[steady] / 1.11 - 1.0) < 0.05)  # strides vary 3 %


@pytest.mark.parametrize("stride_s", [0.95, 1.45])
@pytest.mark.parametrize("start", [0.0, 0.3, 0.6, 0.9])
def test_live_on_another_subject_at_another_cadence(stride_s: float, start: float) -> None:
    """Calibrated on Falisse, walked with Dorschky's hip curve 14 % faster or 31 % slower than
    the prior cadence, from four points of the cycle: after the first detected heel strike
    all are within 3 % of the stride (measured ≤ 2.7 %); the first one, while the cadence is
    still being learnt, within 10 % (measured ≤ 7.9 %, starting at toe-off 31 % too slow)."""
    t, hip, strikes = _walk("dorschky2019", stride_s, seed=2, start=start)
    track = track_phase(t, hip, mode="live", calibration=FALISSE)
    errors = [e for e in _errors_pct(track.heel_strikes_s, strikes, stride_s) if e is not None]
    assert len(errors) >= len(strikes) - 1  # at most the first, too early to see, is missed
    assert abs(errors[0]) < 10.0
    assert max(abs(e) for e in errors[1:]) < 3.0
    assert track.stride_time_s[-1] == pytest.approx(stride_s, rel=0.05)


def test_measured_velocity_uses_the_exact_map_and_must_be_given_always() -> None:
    cal = FALISSE
    ref = GaitReference.from_dataset("falisse2019", stride_time_s=cal.stride_time_s)
    est = GaitPhaseEstimator(0.005, calibration=cal)
    phases = np.arange(0.0, 3.0, 0.005 / cal.stride_time_s)
    errors = []
    for i, p in enumerate(phases):
        s = ref.sample(p)
        e = est.update(
            i * 0.005, math.degrees(s.q_rad[0] + math.pi / 2), math.degrees(s.qd_rad_s[0])
        )
        errors.append((e.phase - p % 1.0 + 0.5) % 1.0 - 0.5)
    assert est.calibration.lag_s == 0.0
    assert np.max(np.abs(errors[len(errors) // 2 :])) < 0.01
    with pytest.raises(DataError, match="velocity"):
        est.update(99.0, 10.0)


def test_a_warm_start_skips_the_warm_up_and_learnt_times_the_whole_pass() -> None:
    """Dorschky's curve 31 % slower than the prior, from toe-off: the live estimator's first
    heel strike is its worst (measured −7.9 %); started warm with what a pass over the same
    walk learnt (and the true phase at the first sample) it is as good as the rest (all
    within 3 %, measured ≤ 2.3 %), and the pass's stride time is the walk's (1.442 s)."""
    t, hip, strikes = _walk("dorschky2019", 1.45, seed=2, start=0.6)
    first = GaitPhaseEstimator(0.01, calibration=FALISSE)
    for ti, yi in zip(t, hip, strict=True):
        first.update(float(ti), float(yi))
    learnt = first.learnt()
    assert learnt.stride_time_s == pytest.approx(1.45, rel=0.02)  # the line through the pass
    warm = GaitPhaseEstimator(0.01, calibration=FALISSE, warm_start=replace(learnt, phase=0.6))
    assert warm.stride_time_s == learnt.stride_time_s
    for ti, yi in zip(t, hip, strict=True):
        warm.update(float(ti), float(yi))
    cold = _errors_pct(first.heel_strikes_s, strikes, 1.45)
    hot = _errors_pct(warm.heel_strikes_s, strikes, 1.45)
    assert abs(cold[0]) > 5.0  # the warm-up this removes
    assert all(e is not None and abs(e) < 3.0 for e in hot)
    assert WarmStart(1.0, 20.0, 1.1, 0.25).reversed() == WarmStart(1.0, 20.0, 1.1, 0.75)
    for bad, field in (
        ((1.0, 0.0, 1.1), "half_range_deg"),
        ((1.0, 20.0, 9.0), "stride_time_s"),
        ((1.0, 20.0, 1.1, 1.5), "phase"),
    ):
        with pytest.raises(ConfigError, match=rf"warm_start\.{field}"):
            WarmStart(*bad)


# -- the offline analysis on synthetic walks ------------------------------------------------------


@pytest.mark.parametrize("stride_s", [0.95, 1.45])
@pytest.mark.parametrize("start", [0.0, 0.3, 0.6, 0.9])
@pytest.mark.parametrize("strides", [3, 8])
def test_offline_finds_every_heel_strike_with_no_warm_up(
    stride_s: float, start: float, strides: int
) -> None:
    """The walks of the live test above, and 2.1-3-stride recordings of them. Offline every
    heel strike is found, the first included (starting at 90 %: a tenth of a stride in, where
    live misses it), all within 4 % of the stride (measured ≤ 3.1 %; live up to 7.9 % on its
    first), and the first is better than live's wherever live sees it. The cadence is the
    walk's own within 3 % (measured ≤ 1.9 %; the prior is 14 % or 31 % off)."""
    t, hip, strikes = _walk(
        "dorschky2019", stride_s, strides=strides, seed=2, start=start, with_end=True
    )
    track = track_phase(t, hip, calibration=FALISSE)
    assert track.mode == "offline"
    errors = _errors_pct(track.heel_strikes_s, strikes[:-1], stride_s)
    assert all(e is not None for e in errors)
    assert max(abs(e) for e in errors) < 4.0
    live = track_phase(t, hip, mode="live", calibration=FALISSE).heel_strikes_s
    live = _errors_pct(live, strikes[:-1], stride_s)
    if live[0] is not None:
        assert abs(errors[0]) < abs(live[0])
    # Nothing else: each detection is one of the walk's heel strikes (the last may be the
    # one that ends the walk, when the estimate is early enough to fall inside it).
    assert compare_events(strikes, track.heel_strikes_s, stride_s).missed == 0
    assert len(track.heel_strikes_s) in (len(strikes) - 1, len(strikes))
    mean_stride_s = (strikes[-1] - strikes[0]) / (len(strikes) - 1)
    assert 120.0 / track.cadence_steps_per_min == pytest.approx(mean_stride_s, rel=0.03)


@pytest.mark.parametrize("start", [0.0, 0.3, 0.6, 0.9])
def test_offline_on_the_calibration_subject_is_within_1_percent(start: float) -> None:
    """Falisse's own curve, 2.1-3 strides at 60 Hz: every heel strike within 1 % (measured
    ≤ 0.82 %; live misses the one 0.11 s in when starting at 90 %)."""
    t, hip, strikes = _walk("falisse2019", 1.11, strides=3, dt_s=1 / 60, start=start)
    errors = _errors_pct(track_phase(t, hip, calibration=FALISSE).heel_strikes_s, strikes, 1.11)
    assert len(errors) == 2 and all(e is not None and abs(e) < 1.0 for e in errors)


def test_heel_strikes_of_a_phase_track() -> None:
    t = np.arange(0.0, 2.5, 0.01)
    phase = (0.9 + t / 1.0) % 1.0  # 90 % at the start, one stride per second
    assert heel_strikes_of(t, phase) == pytest.approx([0.1, 1.1, 2.1])
    dip = phase.copy()
    dip[9:13] = [0.995, 0.002, 0.998, 0.01]  # noise back across 0 % counts once
    assert heel_strikes_of(t, dip).size == 3


# -- the AFO baseline ---------------------------------------------------------------------------


def test_afo_learns_the_frequency_of_a_sinusoid() -> None:
    dt, omega = 0.01, 2 * math.pi / 1.3
    afo = AdaptiveFrequencyOscillator(dt)
    for k in range(3000):
        afo.update(k * dt, 5.0 + 20.0 * math.sin(omega * k * dt))
    assert afo.stride_time_s == pytest.approx(1.3, rel=0.01)
    with pytest.raises(ConfigError, match=r"afo\.nu_phi"):
        AdaptiveFrequencyOscillator(dt, nu_phi=0.0)


def test_afo_state_reversed_plays_the_same_sum_backwards() -> None:
    """Warm-started with its reversed state on the time-reversed sinusoid, the AFO's model
    fits from the first sample (error below 0.5° where a cold start is off by degrees)."""
    dt, omega = 0.01, 2 * math.pi / 1.3
    angle = 5.0 + 20.0 * np.sin(omega * np.arange(3000) * dt)
    afo = AdaptiveFrequencyOscillator(dt, oscillators=1)
    for k, a in enumerate(angle):
        afo.update(k * dt, float(a))
    state = afo.learnt().reversed()
    model = state.offset_deg + state.amplitudes_deg[0] * np.sin(state.phases_rad[0])
    assert model == pytest.approx(angle[-1], abs=0.5)
    back = AdaptiveFrequencyOscillator(dt, oscillators=1, warm_start=state)
    for k, a in enumerate(angle[::-1][:50]):
        back.update(k * dt, float(a))
    assert back.stride_time_s == pytest.approx(1.3, rel=0.01)
    with pytest.raises(ConfigError, match=r"afo\.warm_start"):
        AdaptiveFrequencyOscillator(dt, oscillators=3, warm_start=state)
    with pytest.raises(ConfigError, match="omega_rad_s"):
        AfoState(np.zeros(1), 0.0, np.ones(1), 0.0)


def test_estimator_parameters_and_trials_are_validated() -> None:
    with pytest.raises(ConfigError, match=r"phase\.cutoff_hz"):
        GaitPhaseEstimator(0.01, cutoff_hz=80.0)
    with pytest.raises(ConfigError, match="portrait, afo"):
        track_phase(np.arange(20) * 0.01, np.zeros(20), estimator="kalman")
    with pytest.raises(ConfigError, match="offline, live"):
        track_phase(np.arange(20) * 0.01, np.zeros(20), mode="batch")
    with pytest.raises(ConfigError, match="warm_start"):
        track_phase(np.arange(20) * 0.01, np.zeros(20), warm_start=WarmStart(0.0, 20.0, 1.1))
    with pytest.raises(DataError, match="uniform"):
        track_phase(np.r_[np.arange(10) * 0.01, 1.0 + np.arange(10) * 0.01], np.zeros(20))


# -- the holdout trials (check only) -------------------------------------------------------------

TRIALS = (
    ("falisse2019_subject1_trial_gait_1", FALISSE_STRIDE_S),
    ("opensim_gait10dof18musc_subject01_walk", None),  # stride from its own events
)
ELEVEN = "falisse2019_subject1_all_11_strides.csv"


def _plate_events() -> list[tuple[str, str, float, float]]:
    """(trial, side, force-plate heel strike s, stride s) for every heel strike on file."""
    out = []
    for trial, stride in TRIALS:
        with (HOLDOUT / f"{trial}_events.csv").open() as fh:
            rows = [r for r in csv.DictReader(fh) if r["event"] == "heel_strike"]
        for side in ("r", "l"):
            times = [float(r["time_s"]) for r in rows if r["side"] == side]
            stride_s = stride or float(np.mean(np.diff(times)))
            out += [(trial, side, t, stride_s) for t in times]
    return out


PLATE_EVENTS = _plate_events()


@pytest.fixture(scope="module")
def holdout_tracks():
    """Heel strikes of every estimator and mode on every holdout recording and leg."""
    tracks = {}
    for trial, _ in TRIALS:
        for side in ("r", "l"):
            rec = read_trial(HOLDOUT / f"{trial}_timeseries.csv", f"hip_flexion_{side}_deg")
            for est in ("portrait", "afo"):
                for mode in ("offline", "live"):
                    track = track_phase(rec.t_s, rec.angle_deg, est, mode)
                    tracks[trial, side, est, mode] = track.heel_strikes_s
    rec = read_trial(HOLDOUT / ELEVEN, "hip_flexion_deg", stride_time_s=FALISSE_STRIDE_S)
    for est in ("portrait", "afo"):
        for mode in ("offline", "live"):
            track = track_phase(rec.t_s, rec.angle_deg, est, mode)
            tracks[ELEVEN, "r", est, mode] = track.heel_strikes_s
    tracks["eleven strikes"] = rec.stride_starts_s
    return tracks


def _error_pct(detected, event_s: float, stride_s: float) -> float | None:
    return compare_events(detected, [event_s], stride_s).errors_pct[0]


@pytest.mark.parametrize(
    ("trial", "side", "event_s", "stride_s"),
    [pytest.param(*e, id=f"{e[0].split('_')[0]}-{e[1]}-{e[2]}s") for e in PLATE_EVENTS],
)
def test_holdout_offline_heel_strike_within_5_percent_of_the_stride(
    holdout_tracks, trial: str, side: str, event_s: float, stride_s: float
) -> None:
    """The done-when of issue 3, for every force-plate heel strike, offline, with the default
    (population) calibration. Measured (% of stride): Falisse right −0.2, left +4.5 (0.145 s
    into the recording; live misses it); OpenSim right −2.7, −2.1, left −4.7, −3.0. (With
    Falisse's curve alone, the earlier default: −0.8, +0.7; −3.1, −3.6, −5.5, −4.0.)"""
    error = _error_pct(holdout_tracks[trial, side, "portrait", "offline"], event_s, stride_s)
    assert error is not None and abs(error) < 5.0


def test_holdout_offline_finds_the_opensim_left_contact_at_the_first_sample(
    holdout_tracks,
) -> None:
    """The OpenSim left foot lands as the recording starts: its plate reads 20.5 N at the
    first sample (the events' threshold is 20 N, so contact is at 0 s or just before) and no
    event is on file. Offline, the population calibration finds it 0.031 s in: +2.5 % of the
    stride from 0 s, within issue 3's 5 %. (Falisse's curve alone did not see it.)"""
    trial = "opensim_gait10dof18musc_subject01_walk"
    with (HOLDOUT / f"{trial}_timeseries.csv").open() as fh:
        rows = csv.DictReader(fh)
        grf = [float(next(rows)["grf_l_vertical_N"]) for _ in range(2)]
    assert 20.0 <= grf[0] < 40.0 and grf[1] > grf[0]  # loading starts at the first sample
    stride_s = next(e[3] for e in PLATE_EVENTS if e[:2] == (trial, "l"))
    first = min(holdout_tracks[trial, "l", "portrait", "offline"])
    assert 0.0 <= first < 0.05 * stride_s


def test_holdout_offline_eleven_strides_within_5_percent(holdout_tracks) -> None:
    """All 11 heel strikes of the time-normalised strides laid end to end (1.11 s each), the
    one at the first sample included: measured −1.6…+4.2 %, the first the worst (live: the
    first missed, the rest −1.6…+1.7 %)."""
    strikes = holdout_tracks["eleven strikes"]
    assert len(strikes) == 11
    errors = _errors_pct(holdout_tracks[ELEVEN, "r", "portrait", "offline"], strikes, 1.11)
    assert all(e is not None and abs(e) < 5.0 for e in errors)
    assert len(holdout_tracks[ELEVEN, "r", "portrait", "offline"]) == 11


def test_holdout_live_estimator_honestly(holdout_tracks) -> None:
    """The causal estimator the controller runs, on the same events: its first stride is the
    warm-up. Measured: Falisse right +0.3, left missed (0.145 s in, before any hip extremum);
    OpenSim right −6.0 (first), −2.2, left −7.1 (first), −2.8; 11 strides: the first (at
    the first sample) missed, then −1.6…+1.7. After a recording's first detection all are
    within 5 %; the first within 10 %; only the Falisse left one is missed."""
    missed = []
    for trial, side, event_s, stride_s in PLATE_EVENTS:
        detected = holdout_tracks[trial, side, "portrait", "live"]
        error = _error_pct(detected, event_s, stride_s)
        if error is None:
            missed.append((trial, side))
            continue
        first = abs(event_s - min(detected)) < 0.5 * stride_s
        assert abs(error) < (10.0 if first else 5.0), (trial, side, event_s)
    assert missed == [("falisse2019_subject1_trial_gait_1", "l")]
    strikes = holdout_tracks["eleven strikes"]
    errors = _errors_pct(holdout_tracks[ELEVEN, "r", "portrait", "live"], strikes, 1.11)
    assert errors[0] is None  # at the first sample: nothing to see it by
    assert all(e is not None and abs(e) < 5.0 for e in errors[1:])


def test_holdout_afo_baseline(holdout_tracks) -> None:
    """The AFO on the same data, same calibration. Offline (the same six passes): Falisse
    right +0.6, left −4.9; OpenSim right +0.3, +0.2, left −1.0, −0.5; 11 strides −0.9…+3.8:
    all within 5 %. Live it misses the Falisse left one (0.145 s in) and is far off on its
    warm-up (Falisse right −10.6, OpenSim right −22.6 then +8.4; left −0.8, −0.1), and misses
    the first of the 11 strides (then −2.4…+13.5). Offline finds all."""
    live_missed = 0
    for trial, side, event_s, stride_s in PLATE_EVENTS:
        offline = _error_pct(holdout_tracks[trial, side, "afo", "offline"], event_s, stride_s)
        assert offline is not None and abs(offline) < 5.0, (trial, side, event_s)
        live_missed += (
            _error_pct(holdout_tracks[trial, side, "afo", "live"], event_s, stride_s) is None
        )
    assert live_missed == 1
    strikes = holdout_tracks["eleven strikes"]
    errors = _errors_pct(holdout_tracks[ELEVEN, "r", "afo", "offline"], strikes, 1.11)
    assert all(e is not None and abs(e) < 5.0 for e in errors)
