"""Recorded trials: the two CSV layouts, their errors, and scoring events."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.phase.trials import check_samples, compare_events, read_trial


def test_a_time_series_names_the_missing_column(tmp_path: Path) -> None:
    path = tmp_path / "trial.csv"
    path.write_text("t,hip\n" + "".join(f"{0.01 * i},{i}\n" for i in range(20)))
    with pytest.raises(DataError, match=r"no column 'time_s'; the file has: t, hip \(without"):
        read_trial(path, "hip")
    trial = read_trial(path, "hip", time_column="t")
    assert trial.t_s.size == 20 and trial.angle_deg[-1] == 19.0 and trial.stride_starts_s == ()
    with pytest.raises(DataError, match="no column 'knee'"):
        read_trial(path, "knee", time_column="t")
    path.write_text("time_s,hip\n" + "".join(f"{0.01 * i},x\n" for i in range(20)))
    with pytest.raises(DataError, match="non-numeric"):
        read_trial(path, "hip")
    with pytest.raises(DataError, match="cannot be read"):
        read_trial(tmp_path / "missing.csv", "hip")


def test_rows_at_a_sample_rate_need_no_time_column(tmp_path: Path) -> None:
    path = tmp_path / "trial.csv"
    path.write_text("hip\n" + "".join(f"{i}\n" for i in range(20)))
    trial = read_trial(path, "hip", sample_rate_hz=50.0)
    assert trial.t_s == pytest.approx(np.arange(20) * 0.02)
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        read_trial(path, "hip", sample_rate_hz=0.0)


def test_time_normalised_strides_are_laid_end_to_end(tmp_path: Path) -> None:
    path = tmp_path / "strides.csv"
    rows = [(s, pct, 10.0 * s + pct / 10.0) for s in (1, 2, 3) for pct in range(0, 100, 20)]
    path.write_text("stride,gait_cycle_pct,hip\n" + "".join(f"{s},{p},{h}\n" for s, p, h in rows))
    trial = read_trial(path, "hip", stride_time_s=1.2)
    assert trial.t_s == pytest.approx(np.arange(15) * 0.24)
    assert trial.stride_starts_s == pytest.approx((0.0, 1.2, 2.4))
    assert trial.angle_deg[5] == pytest.approx(20.0)
    with pytest.raises(DataError, match="stride time"):  # the hint when no time is given
        read_trial(path, "hip")
    with pytest.raises(ConfigError, match="give one of them"):
        read_trial(path, "hip", sample_rate_hz=100.0, stride_time_s=1.2)
    with pytest.raises(ConfigError, match="stride_time_s"):
        read_trial(path, "hip", stride_time_s=10.0)
    path.write_text(
        "stride,gait_cycle_pct,hip\n" + "".join(f"{s},{(p + 20) % 100},{h}\n" for s, p, h in rows)
    )
    with pytest.raises(DataError, match="start at 0 in each stride"):
        read_trial(path, "hip", stride_time_s=1.2)


def test_samples_must_be_uniform_finite_and_enough() -> None:
    t, y, dt = check_samples(np.arange(12) * 0.01, np.zeros(12))
    assert dt == pytest.approx(0.01) and t.size == y.size == 12
    with pytest.raises(DataError, match="uniform"):
        check_samples(np.r_[np.arange(10) * 0.01, 1.0 + np.arange(10) * 0.01], np.zeros(20))
    with pytest.raises(DataError, match="at least 10"):
        check_samples(np.arange(5) * 0.01, np.zeros(5))
    with pytest.raises(DataError, match="non-finite"):
        check_samples(np.arange(12) * 0.01, np.r_[np.zeros(11), np.nan])


def test_compare_events_matches_the_nearest_within_half_a_stride() -> None:
    c = compare_events([1.02, 2.3, 5.0], [1.0, 2.0, 3.9], 1.0)
    assert c.errors_s[0] == pytest.approx(0.02) and c.errors_s[1] == pytest.approx(0.3)
    assert c.errors_s[2] is None and c.missed == 1
    assert c.errors_pct[0] == pytest.approx(2.0) and c.max_abs_error_pct == pytest.approx(30.0)
    assert compare_events([], [1.0], 1.0).missed == 1
    with pytest.raises(ConfigError, match="stride_s"):
        compare_events([1.0], [1.0], 0.0)
