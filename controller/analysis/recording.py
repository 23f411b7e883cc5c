"""Import of one gait-lab trial: joint angles, EMG at its own rate, and heel-strike events.

A trial is a CSV (read with :func:`controller.phase.trials.read_columns`, or
:func:`controller.phase.trials.read_trial` for time-normalised strides) whose columns are named by
a :class:`TrialSpec`:

* joint angles in degrees, one row per sample, on a time column (s) or at a stated rate;
* EMG (V or mV: the envelope is normalised, so the unit drops out) in the same file on the
  same clock, or in its own file with its own time column, e.g. 2 kHz beside 100 Hz angles;
  the two clocks must be the same clock (a stride's heel strikes are looked up in both);
* heel strikes: from an events file ``side,event,time_s`` (rows ``heel_strike`` of the
  analysed leg are used, like the force-plate events of a gait lab's trials), or from
  the file itself when it holds time-normalised strides (``stride``, ``gait_cycle_pct``;
  each stride is then complete and closes on itself), or else, later, from the hip angle.

Bad files give errors that name the file and the column: a missing column (with those the
file has), time that does not increase (with the row), a time column whose step changes or
a column filled only every k-th row (two sample rates mixed in one file), empty cells.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError, DataError
from controller.phase.events import check_ranges
from controller.phase.trials import check_samples, read_columns, read_trial

EVENT_COLUMNS = ("side", "event", "time_s")
HEEL_STRIKE = "heel_strike"
MIXED_RATES_HINT = (
    "mixed sample rates in one file; give each rate its own file and time column "
    "(emg_file, emg_time_column)"
)
STRIDES_FROM = ("events", "file", "hip")
"""Where a trial's heel strikes come from: its events file, its time-normalised strides, or
its hip angle."""


@dataclass(frozen=True, slots=True)
class TrialSpec:
    """Where one trial's data are and what its columns are called.

    Attributes:
        path: the CSV of angles (and EMG, when ``emg_path`` is None).
        angles: variable name (``hip``, ``knee``, ``ankle`` ...) -> column, degrees.
        emg: muscle name (``TA``, ``RF`` ...) -> column, V or mV.
        time_column: the time column, s (unless ``sample_rate_hz``).
        sample_rate_hz: rows are samples at this rate, Hz (no time column).
        stride_time_s: the file holds time-normalised strides, each this long, s.
        emg_path: the EMG's own CSV (None: the EMG columns are in ``path``).
        emg_time_column: its time column, s (None: ``time_column``).
        emg_sample_rate_hz: its rows are samples at this rate, Hz (no time column).
        events_path: CSV of ``side,event,time_s`` (None: no events).
        side: the analysed leg's label in the events file (``r`` or ``l`` in the holdout).
    """

    path: Path
    angles: Mapping[str, str] = field(default_factory=dict)
    emg: Mapping[str, str] = field(default_factory=dict)
    time_column: str = "time_s"
    sample_rate_hz: float | None = None
    stride_time_s: float | None = None
    emg_path: Path | None = None
    emg_time_column: str | None = None
    emg_sample_rate_hz: float | None = None
    events_path: Path | None = None
    side: str = "r"

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles", MappingProxyType(dict(self.angles)))
        object.__setattr__(self, "emg", MappingProxyType(dict(self.emg)))
        if not self.angles and not self.emg:
            raise ConfigError("angles, emg: a trial needs at least one angle or EMG column")
        for name in self.emg:
            if name in self.angles:
                raise ConfigError(
                    f"emg.{name}: {name!r} is already an angle; variable names must be unique"
                )
        if self.stride_time_s is not None and (self.emg or self.events_path is not None):
            raise ConfigError(
                "stride_time_s: time-normalised strides carry their own heel strikes and no "
                "clock; give emg and events_file only with a time series"
            )
        if self.emg_path is None and (
            self.emg_time_column is not None or self.emg_sample_rate_hz is not None
        ):
            raise ConfigError(
                "emg_time_column, emg_sample_rate_hz: only with emg_file (EMG in the angles' "
                "file shares their time column)"
            )

    @property
    def strides_from(self) -> str:
        """``"file"``, ``"events"`` or ``"hip"`` (see :data:`STRIDES_FROM`)."""
        if self.stride_time_s is not None:
            return "file"
        return "hip" if self.events_path is None else "events"


@dataclass(frozen=True, slots=True, eq=False)
class Channels:
    """Columns sampled on one clock.

    Attributes:
        t_s: sample times, s, uniform. values: name -> samples. rate_hz: sample rate, Hz.
    """

    t_s: NDArray[np.float64]
    values: Mapping[str, NDArray[np.float64]]
    rate_hz: float


@dataclass(frozen=True, slots=True, eq=False)
class Recording:
    """One imported trial.

    Attributes:
        angles: joint angles, degrees (None for an EMG-only trial).
        emg: raw EMG (None without EMG).
        heel_strikes_s: heel strikes from the events or the file, s (None: find them from
            the hip angle).
        span_s: (start, end) of the time both clocks cover, s; a stride must lie inside.
        closed: the strides are time-normalised and close on themselves
            (:func:`~controller.analysis.strides.resample_strides`).
    """

    angles: Channels | None
    emg: Channels | None
    heel_strikes_s: tuple[float, ...] | None
    span_s: tuple[float, float]
    closed: bool = False


def check_time(path: Path, column: str, t_s: NDArray[np.float64]) -> float:
    """The sampling interval (s) of a time column, after checking it names what is wrong.

    Raises:
        DataError: an empty cell, time not increasing, or a step that changes by more than
            25 % (mixed rates); the message names the file, the column and the data row
            (1 = the first row after the header).
    """
    empty = np.flatnonzero(~np.isfinite(t_s))
    if empty.size:
        raise DataError(f"{path}: time column {column!r} is empty at data row {empty[0] + 1}")
    steps = np.diff(t_s)
    back = np.flatnonzero(steps <= 0.0)
    if back.size:
        i = int(back[0])
        raise DataError(
            f"{path}: time column {column!r} does not increase at data row {i + 2} "
            f"(t = {t_s[i + 1]:.6g} s after {t_s[i]:.6g} s)"
        )
    first = float(steps[0])
    odd = np.flatnonzero(np.abs(steps - first) > 0.25 * first)
    if odd.size:
        i = int(odd[0])
        raise DataError(
            f"{path}: time column {column!r} steps by {first:.6g} s ({1.0 / first:.6g} Hz) up "
            f"to data row {i + 1}, then by {steps[i]:.6g} s ({1.0 / steps[i]:.6g} Hz): "
            f"{MIXED_RATES_HINT}"
        )
    dt = float(np.median(steps))
    return dt


def check_filled(path: Path, column: str, values: NDArray[np.float64], rate_hz: float) -> None:
    """DataError for empty cells, naming a column filled only every k-th row as mixed rates."""
    filled = np.flatnonzero(np.isfinite(values))
    if filled.size == values.size:
        return
    gaps = np.diff(filled)
    if gaps.size >= 2 and int(np.median(gaps)) > 1:
        k = int(np.median(gaps))
        raise DataError(
            f"{path}: column {column!r} has a value on every {k}th row only (about "
            f"{rate_hz / k:.4g} Hz in rows of {rate_hz:.4g} Hz): {MIXED_RATES_HINT}"
        )
    first = int(np.flatnonzero(~np.isfinite(values))[0])
    raise DataError(
        f"{path}: column {column!r} has {values.size - filled.size} empty cells "
        f"(the first at data row {first + 1})"
    )


def _read_channels(
    path: Path,
    groups: list[Mapping[str, str]],
    time_column: str,
    sample_rate_hz: float | None,
) -> list[Channels]:
    """Each group of columns (name -> column) of one file on the file's clock."""
    if sample_rate_hz is not None:
        check_ranges(("sample_rate_hz", sample_rate_hz, 1.0, 100_000.0))
    columns = [c for g in groups for c in g.values()]
    wanted = columns if sample_rate_hz is not None else [time_column, *columns]
    raw = read_columns(path, list(dict.fromkeys(wanted)), missing=math.nan)
    n = raw[columns[0]].size
    if sample_rate_hz is None:
        t = raw[time_column]
        dt = check_time(path, time_column, t)
    else:
        t, dt = np.arange(n) / sample_rate_hz, 1.0 / sample_rate_hz
    out = []
    for group in groups:
        values = {}
        for name, column in group.items():
            check_filled(path, column, raw[column], 1.0 / dt)
            t, values[name], dt = check_samples(t, raw[column])
        out.append(Channels(t, MappingProxyType(values), 1.0 / dt))
    return out


def read_heel_strikes(path: Path, side: str) -> tuple[float, ...]:
    """Heel strikes (s) of one leg from an events file with columns ``side,event,time_s``.

    Raises:
        DataError: unreadable file, a missing column, a bad time, or no heel strike of that
            side (the message lists the sides and events the file has).
    """
    try:
        with Path(path).open(newline="", encoding="utf-8") as fh:
            lines = [r for r in csv.reader(fh) if r]
    except OSError as err:
        raise DataError(f"{path}: cannot be read ({err.strerror})") from err
    header = [h.strip() for h in lines[0]] if lines else []
    missing = [c for c in EVENT_COLUMNS if c not in header]
    if missing:
        raise DataError(
            f"{path}: an events file needs the columns {', '.join(EVENT_COLUMNS)}; "
            f"missing {', '.join(missing)} (the file has: {', '.join(header) or 'nothing'})"
        )
    side_i, event_i, time_i = (header.index(c) for c in EVENT_COLUMNS)
    rows = [[cell.strip() for cell in r] for r in lines[1:]]
    times = []
    for i, row in enumerate(rows, start=1):
        if len(row) > max(side_i, event_i, time_i) and (row[side_i], row[event_i]) == (
            side,
            HEEL_STRIKE,
        ):
            try:
                times.append(float(row[time_i]))
            except ValueError as err:
                raise DataError(f"{path}: time_s at data row {i} is not a number") from err
    if not times:
        width = max(side_i, event_i) + 1
        kinds = sorted({f"{r[side_i]} {r[event_i]}" for r in rows if len(r) >= width})
        has = ", ".join(kinds) or "no events"
        raise DataError(f"{path}: no {HEEL_STRIKE} events of side {side!r}; the file has: {has}")
    return tuple(sorted(times))


def read_recording(spec: TrialSpec) -> Recording:
    """Import one trial as :class:`TrialSpec` describes it.

    Raises:
        ConfigError: a sample rate out of range.
        DataError: see the module doc; the message names the file and the column.
    """
    if spec.stride_time_s is not None:
        return _normalised(spec)
    groups = [spec.angles] if spec.angles else []
    if spec.emg and spec.emg_path is None:
        groups.append(spec.emg)
    read = _read_channels(spec.path, groups, spec.time_column, spec.sample_rate_hz)
    angles = read[0] if spec.angles else None
    emg = read[-1] if spec.emg and spec.emg_path is None else None
    if spec.emg and spec.emg_path is not None:
        (emg,) = _read_channels(
            spec.emg_path,
            [spec.emg],
            spec.emg_time_column or spec.time_column,
            spec.emg_sample_rate_hz,
        )
    clocks = [c.t_s for c in (angles, emg) if c is not None]
    start, end = max(float(t[0]) for t in clocks), min(float(t[-1]) for t in clocks)
    if start >= end:
        raise DataError(
            f"{spec.emg_path}: the EMG's time ({emg.t_s[0]:.6g}-{emg.t_s[-1]:.6g} s) and the "
            f"angles' ({angles.t_s[0]:.6g}-{angles.t_s[-1]:.6g} s) do not overlap"
            if angles is not None and emg is not None
            else f"{spec.path}: the recording spans no time"
        )
    strikes = None if spec.events_path is None else read_heel_strikes(spec.events_path, spec.side)
    return Recording(angles, emg, strikes, (start, end))


def _normalised(spec: TrialSpec) -> Recording:
    """Time-normalised strides: every stride is complete, its end the next one's start."""
    stride_s = float(spec.stride_time_s or 0.0)
    trials = {
        name: read_trial(spec.path, column, stride_time_s=stride_s)
        for name, column in spec.angles.items()
    }
    first = next(iter(trials.values()))
    strikes = (*first.stride_starts_s, first.stride_starts_s[-1] + stride_s)
    values = MappingProxyType({name: trial.angle_deg for name, trial in trials.items()})
    channels = Channels(first.t_s, values, 1.0 / float(np.median(np.diff(first.t_s))))
    return Recording(channels, None, strikes, (strikes[0], strikes[-1]), closed=True)
