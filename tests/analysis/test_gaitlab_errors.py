"""Gait-lab import and experiment files: every bad input names the file, column or field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.analysis import (
    ExperimentError,
    TrialSpec,
    analyse,
    build_experiment,
    load_experiment,
    read_heel_strikes,
    read_recording,
)
from controller.errors import ConfigError, DataError
from tests.analysis.test_gaitlab import sine_trial, write_csv, write_experiment


def _series(tmp_path: Path, t: np.ndarray, **columns: np.ndarray) -> Path:
    return write_csv(tmp_path / "trial.csv", {"time_s": t, **columns})


def test_a_missing_column_is_named_with_those_the_file_has(tmp_path: Path) -> None:
    t = np.arange(50) * 0.01
    path = _series(tmp_path, t, hip_deg=np.sin(t))
    with pytest.raises(DataError, match=r"no column 'knee_deg'; the file has: time_s, hip_deg"):
        read_recording(TrialSpec(path, angles={"hip": "hip_deg", "knee": "knee_deg"}))
    with pytest.raises(DataError, match=r"no column 'time'; the file has: time_s, hip_deg"):
        read_recording(TrialSpec(path, angles={"hip": "hip_deg"}, time_column="time"))
    rec = read_recording(TrialSpec(path, angles={"hip": "hip_deg"}, sample_rate_hz=50.0))
    assert rec.angles is not None and rec.angles.rate_hz == pytest.approx(50.0)


def test_time_that_does_not_increase_is_named_with_its_row(tmp_path: Path) -> None:
    t = np.arange(50) * 0.01
    t[5] = t[3]  # data row 6 goes back in time
    path = _series(tmp_path, t, hip_deg=np.zeros(50))
    with pytest.raises(DataError, match=r"'time_s' does not increase at data row 6 \(t = 0.03 s"):
        read_recording(TrialSpec(path, angles={"hip": "hip_deg"}))


def test_two_rates_in_one_file_are_refused_as_mixed_rates(tmp_path: Path) -> None:
    # the time column changes its step from 10 ms to 0.5 ms after row 21
    t = np.r_[np.arange(20) * 0.01, 0.2 + np.arange(40) * 0.0005]
    path = _series(tmp_path, t, hip_deg=np.zeros(60))
    with pytest.raises(
        DataError,
        match=r"'time_s' steps by 0.01 s \(100 Hz\) up to data row 21, then by 0.0005 s "
        r"\(2000 Hz\): mixed sample rates",
    ):
        read_recording(TrialSpec(path, angles={"hip": "hip_deg"}))
    # EMG rows at 2 kHz, the angle filled only on every 20th row
    t = np.arange(400) * 0.0005
    lines = ["time_s,hip_deg,emg_ta"]
    for i, ti in enumerate(t):
        lines.append(f"{ti:.4f},{'1.5' if i % 20 == 0 else ''},{np.sin(i):.4f}")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DataError, match=r"'hip_deg' has a value on every 20th row only \(about 100 Hz.*mixed"
    ):
        read_recording(TrialSpec(path, angles={"hip": "hip_deg"}, emg={"TA": "emg_ta"}))
    lines[5] = "0.0020,1.0,"  # data row 5 (line 6 of the file)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"'emg_ta' has 1 empty cells \(the first at data row 5\)"):
        read_recording(TrialSpec(path, emg={"TA": "emg_ta"}))


def test_events_files_are_checked(tmp_path: Path) -> None:
    path = tmp_path / "events.csv"
    path.write_text("side,event,t\nr,heel_strike,1.0\n")
    with pytest.raises(DataError, match=r"needs the columns side, event, time_s; missing time_s"):
        read_heel_strikes(path, "r")
    path.write_text("side,event,time_s\nl,heel_strike,1.0\nl,toe_off,1.6\nr,toe_off,1.1\n")
    with pytest.raises(
        DataError,
        match=r"no heel_strike events of side 'r'; the file has: l heel_strike, l toe_off",
    ):
        read_heel_strikes(path, "r")
    path.write_text("side,event,time_s\nr,heel_strike,2.2\nr,heel_strike,1.1\nr,heel_strike,x\n")
    with pytest.raises(DataError, match="time_s at data row 3 is not a number"):
        read_heel_strikes(path, "r")
    path.write_text(" side , event , time_s\n r , heel_strike , 2.2\nr,heel_strike,1.1\n")
    assert read_heel_strikes(path, "r") == (1.1, 2.2)


def test_a_trial_spec_refuses_what_cannot_work(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="at least one angle or EMG column"):
        TrialSpec(tmp_path / "x.csv")
    with pytest.raises(ConfigError, match=r"emg.hip: 'hip' is already an angle"):
        TrialSpec(tmp_path / "x.csv", angles={"hip": "a"}, emg={"hip": "b"})
    with pytest.raises(ConfigError, match="stride_time_s: time-normalised strides"):
        TrialSpec(tmp_path / "x.csv", angles={"hip": "a"}, emg={"TA": "b"}, stride_time_s=1.1)
    with pytest.raises(ConfigError, match="emg_time_column, emg_sample_rate_hz: only with"):
        TrialSpec(tmp_path / "x.csv", emg={"TA": "b"}, emg_time_column="t")


def test_experiment_files_name_the_bad_field(tmp_path: Path) -> None:
    good = {"file": "walk.csv", "condition": "a", "angles": {"hip": "hip_deg"}}

    def error(raw: dict) -> str:
        with pytest.raises(ExperimentError) as info:
            build_experiment(raw, tmp_path)
        return str(info.value)

    assert "trial[2].condition: missing (required)" in error(
        {"trial": [good, {"file": "b.csv", "angles": {"hip": "h"}}]}
    )
    message = error({"trial": [{**good, "angels": {"hip": "h"}}]})
    assert "trial[1].angels: unknown key; allowed here: file, condition, time_column" in message
    assert "discard_stride: unknown key; allowed here: title, discard_strides" in error(
        {"discard_stride": 3, "trial": [good]}
    )
    assert "discard_strides = -1: allowed range is 0-10000" in error(
        {"discard_strides": -1, "trial": [good]}
    )
    assert "emg_mean_window_s = 0.0: allowed range is 0.01-60 s" in error(
        {"emg_mean_window_s": 0.0, "trial": [good]}
    )
    assert "compare = ['a', 'b']: give two different conditions of the trials: a" in error(
        {"compare": ["a", "b"], "trial": [good]}
    )
    assert "trial[1].emg.hip: 'hip' is already an angle" in error(
        {"trial": [{**good, "emg": {"hip": "x"}}]}
    )
    message = error({"trial": [good, {**good, "angles": {"hip": "h", "knee": "k"}}]})
    assert "trial[2] (walk.csv): condition 'a' needs the same angles and emg" in message
    assert "trial: missing (required)" in error({})
    (tmp_path / "bad.toml").write_text("discard_strides = \n")
    with pytest.raises(ExperimentError, match="not valid TOML"):
        load_experiment(tmp_path / "bad.toml")
    with pytest.raises(ExperimentError, match="cannot be read"):
        load_experiment(tmp_path / "missing.toml")


def test_analysis_errors_name_the_trial_and_what_is_missing(tmp_path: Path) -> None:
    trial = sine_trial(tmp_path, [20.0] * 6)
    no_events = {k: v for k, v in trial.items() if k != "events_file"}
    no_hip = {**no_events, "angles": {"knee": "knee_deg"}}
    path = write_experiment(tmp_path / "x.toml", [no_hip])
    with pytest.raises(ExperimentError, match=r"trial\[1\] \(walk.csv\): heel strikes need"):
        analyse(load_experiment(path))
    path = write_experiment(tmp_path / "x.toml", [trial], discard_strides=3)
    with pytest.raises(
        DataError,
        match=r"condition 'walk': no stride kept \(discard_strides = 3\); trial\[1\] "
        r"\(walk.csv\): 7 heel strikes \(events\), 6 strides, 6 discarded, 0 rejected",
    ):
        analyse(load_experiment(path))


def test_emg_on_another_clock_must_overlap_the_angles(tmp_path: Path) -> None:
    t = np.arange(200) * 0.01
    angles = _series(tmp_path, t, hip_deg=np.sin(t))
    emg = write_csv(
        tmp_path / "emg.csv", {"time_s": 100.0 + np.arange(4000) * 0.0005, "ta": np.ones(4000)}
    )
    spec = TrialSpec(angles, angles={"hip": "hip_deg"}, emg={"TA": "ta"}, emg_path=emg)
    with pytest.raises(
        DataError, match=r"EMG's time \(100-101.999 s\) and the angles' \(0-1.99 s\)"
    ):
        read_recording(spec)
    with pytest.raises(ConfigError, match=r"sample_rate_hz = 0\.5: allowed range is 1-100000"):
        read_recording(TrialSpec(angles, angles={"hip": "hip_deg"}, sample_rate_hz=0.5))
