"""Recorded trials: reading them from CSV, and scoring detected gait events against reference
events (force plates).

Two layouts are read (angles in degrees, one row per sample):

* *Time series*: a time column (s, uniform steps), or ``sample_rate_hz`` when the file has
  none (time = row index / rate).
* *Time-normalised strides* ("long format", like ``falisse2019_subject1_all_11_strides.csv``):
  columns ``stride`` and ``gait_cycle_pct``, each stride resampled to the same points from
  0 % (its heel strike); with ``stride_time_s`` the strides are laid end to end,
  ``t = (stride index + pct / 100) · stride_time_s``, and every stride's first row is a heel
  strike (:attr:`Trial.stride_starts_s`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError, DataError
from controller.phase.events import check_ranges

STRIDE_COLUMN = "stride"
PCT_COLUMN = "gait_cycle_pct"
MIN_SAMPLES = 10


@dataclass(frozen=True, slots=True, eq=False)
class Trial:
    """One angle of a recorded trial.

    Attributes:
        t_s: sample times, s, uniform. angle_deg: the angle, degrees.
        stride_starts_s: heel strikes the file itself states (the first row of each
            time-normalised stride), s; empty for a time series.
    """

    t_s: NDArray[np.float64]
    angle_deg: NDArray[np.float64]
    stride_starts_s: tuple[float, ...] = ()


def check_samples(
    t_s: ArrayLike, angle_deg: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Times and angles as float arrays, and the sampling interval, s.

    Raises:
        DataError: fewer than 10 samples, unequal lengths, non-finite values, or times not
            increasing in uniform steps (within 25 %).
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(angle_deg, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < MIN_SAMPLES:
        raise DataError("a trial needs at least 10 samples of time and angle of equal length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise DataError("the trial holds non-finite times or angles")
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0.0 or np.any(np.abs(steps - dt) > 0.25 * dt):
        raise DataError("the time column must increase in uniform steps (within 25 %)")
    return t, y, dt


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    try:
        with Path(path).open(newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r]
    except OSError as err:
        raise DataError(f"{path}: cannot be read ({err.strerror})") from err
    if len(rows) < MIN_SAMPLES + 1:
        raise DataError(f"{path}: expected a header and at least {MIN_SAMPLES} data rows")
    return [h.strip() for h in rows[0]], rows[1:]


def _column(
    path: Path, header: list[str], rows: list[list[str]], name: str, missing: float | None = None
) -> NDArray:
    if name not in header:
        raise DataError(f"{path}: no column {name!r}; the file has: {', '.join(header)}")
    i = header.index(name)
    try:
        if missing is None:
            return np.array([float(r[i]) for r in rows])
        return np.array([float(r[i]) if i < len(r) and r[i].strip() else missing for r in rows])
    except (ValueError, IndexError) as err:
        raise DataError(f"{path}: non-numeric or missing value in {name!r}") from err


def read_columns(
    path: Path, names: Sequence[str], *, missing: float | None = None
) -> dict[str, NDArray[np.float64]]:
    """Several numeric columns of one CSV, the file read once (a 2 kHz EMG file is large).

    Args:
        path: the CSV file.
        names: the columns wanted.
        missing: the value an empty cell becomes (NaN lets the caller see a column sampled
            more slowly than the rows); None: an empty cell is an error.

    Raises:
        DataError: unreadable file, too few rows, a missing column (the message lists those
            present), or a non-numeric value.
    """
    header, rows = _read_rows(path)
    return {name: _column(path, header, rows, name, missing) for name in names}


def read_trial(
    path: Path,
    angle_column: str,
    time_column: str = "time_s",
    *,
    sample_rate_hz: float | None = None,
    stride_time_s: float | None = None,
) -> Trial:
    """One angle column (degrees) of a recorded trial, with its sample times.

    Args:
        path: the CSV file.
        angle_column: the angle's column.
        time_column: the time column (s), for a time series without ``sample_rate_hz``.
        sample_rate_hz: rows are samples at this rate (Hz, 1-10000); no time column needed.
        stride_time_s: the file is time-normalised strides (``stride``, ``gait_cycle_pct``)
            each lasting this long (s, 0.4-4).

    Raises:
        ConfigError: both ``sample_rate_hz`` and ``stride_time_s``, or one out of range.
        DataError: unreadable file, a missing column (the message lists those present),
            non-numeric values, too few rows, or strides whose percentages do not run from
            0 upwards below 100.
    """
    if sample_rate_hz is not None and stride_time_s is not None:
        raise ConfigError("sample_rate_hz, stride_time_s: give one of them, not both")
    header, rows = _read_rows(path)
    angle = _column(path, header, rows, angle_column)
    if sample_rate_hz is not None:
        check_ranges(("sample_rate_hz", sample_rate_hz, 1.0, 10000.0))
        return Trial(np.arange(angle.size) / sample_rate_hz, angle)
    if stride_time_s is None:
        if time_column not in header:
            hint = (
                "time-normalised strides: give their stride time"
                if PCT_COLUMN in header
                else "without times, give the sample rate"
            )
            raise DataError(
                f"{path}: no column {time_column!r}; the file has: {', '.join(header)} ({hint})"
            )
        return Trial(_column(path, header, rows, time_column), angle)
    check_ranges(("stride_time_s", stride_time_s, 0.4, 4.0))
    stride = _column(path, header, rows, STRIDE_COLUMN)
    pct = _column(path, header, rows, PCT_COLUMN)
    new = np.r_[True, stride[1:] != stride[:-1]]
    index = np.cumsum(new) - 1
    within = ~new
    if not (
        np.all(pct[new] == 0.0)
        and np.all((pct >= 0.0) & (pct < 100.0))
        and np.all(pct[1:][within[1:]] > pct[:-1][within[1:]])
    ):
        raise DataError(
            f"{path}: {PCT_COLUMN!r} must start at 0 in each stride and increase below 100"
        )
    t = (index + pct / 100.0) * stride_time_s
    return Trial(t, angle, tuple(float(s) for s in t[new]))


@dataclass(frozen=True, slots=True)
class EventComparison:
    """Detected heel strikes against reference events (e.g. from force plates).

    Attributes:
        errors_s: detected − reference for each matched event, s (None where missed).
        stride_s: the stride time the errors are expressed against, s.
    """

    errors_s: tuple[float | None, ...]
    stride_s: float

    @property
    def errors_pct(self) -> tuple[float | None, ...]:
        """Errors as a percentage of the stride."""
        return tuple(None if e is None else 100.0 * e / self.stride_s for e in self.errors_s)

    @property
    def max_abs_error_pct(self) -> float:
        """Largest matched error, % of stride (NaN when nothing matched)."""
        matched = [abs(e) for e in self.errors_pct if e is not None]
        return max(matched) if matched else math.nan

    @property
    def missed(self) -> int:
        """Reference events with no detection within half a stride."""
        return sum(e is None for e in self.errors_s)


def compare_events(
    detected_s: ArrayLike, reference_s: ArrayLike, stride_s: float
) -> EventComparison:
    """Match each reference event with the nearest detection within half a stride.

    Raises:
        ConfigError: a stride time that is not positive.
    """
    if not stride_s > 0.0:
        raise ConfigError(f"stride_s = {stride_s!r}: allowed range is > 0 s")
    det = np.asarray(detected_s, dtype=float)
    errors: list[float | None] = []
    for ref in np.asarray(reference_s, dtype=float):
        if det.size == 0:
            errors.append(None)
            continue
        nearest = float(det[np.argmin(np.abs(det - ref))])
        errors.append(nearest - ref if abs(nearest - ref) <= 0.5 * stride_s else None)
    return EventComparison(tuple(errors), stride_s)
