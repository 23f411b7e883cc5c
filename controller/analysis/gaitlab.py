"""A gait-lab experiment: trials in conditions, described by a TOML file, analysed as in seed
002 §3.3 (docs/science.md §6).

Example (paths are relative to the TOML file)::

    title = "treadmill, 3.3 km/h"      # optional: the plots' title
    discard_strides = 20               # first and last N strides of each trial (seed: 20)
    emg_mean_window_s = 1.0            # moving mean subtracted from the EMG, s
    compare = ["without exoskeleton", "with exoskeleton"]   # optional: B − A
    [[trial]]
    file = "walk_exo_3kmh.csv"
    condition = "with exoskeleton"
    time_column = "time_s"             # or sample_rate_hz = 100
    angles = { hip = "hip_flexion_r_deg", knee = "knee_flexion_r_deg" }
    emg = { TA = "emg_ta_mv", RF = "emg_rf_mv" }   # optional
    emg_file = "walk_exo_3kmh_emg.csv"             # optional: the EMG's own file ...
    emg_time_column = "time_s"                     # ... and time column (or emg_sample_rate_hz)
    events_file = "walk_exo_3kmh_events.csv"       # optional: side,event,time_s
    side = "r"                                     # the leg of the events (default r)
    # stride_time_s = 1.11   # the file holds time-normalised strides (stride, gait_cycle_pct)

For each trial: import (:mod:`controller.analysis.recording`), heel strikes from the events,
the file or the hip angle, strides kept (:mod:`controller.analysis.strides`), EMG envelopes
(:mod:`controller.analysis.emg`) normalised to each muscle's maximum over all trials; then
per condition, mean ± SD over every stride kept of its trials
(:mod:`controller.analysis.profiles`), and the difference of the two compared conditions.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError

from controller.analysis.emg import DEFAULT_MEAN_WINDOW_S, emg_envelope, normalise_to_max
from controller.analysis.profiles import Difference, Profile
from controller.analysis.recording import Recording, TrialSpec, read_recording
from controller.analysis.strides import (
    SEED_DISCARD_STRIDES,
    StrideSelection,
    heel_strikes_from_hip,
    resample_strides,
    select_strides,
)
from controller.errors import ConfigError, DataError

ANGLES, EMG = "angles", "emg"
"""The variable groups: one plot each."""
Progress = Callable[[int, int], None]


class ExperimentError(ConfigError):
    """An experiment file is malformed or names something that is not there."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TrialSection(_Section):
    file: str
    condition: str
    time_column: str = "time_s"
    sample_rate_hz: float | None = None
    stride_time_s: float | None = None
    angles: dict[str, str] = {}
    emg: dict[str, str] = {}
    emg_file: str | None = None
    emg_time_column: str | None = None
    emg_sample_rate_hz: float | None = None
    events_file: str | None = None
    side: str = "r"


class ExperimentFile(_Section):
    title: str | None = None
    discard_strides: int = SEED_DISCARD_STRIDES
    emg_mean_window_s: float = DEFAULT_MEAN_WINDOW_S
    compare: list[str] | None = None
    trial: list[TrialSection]


@dataclass(frozen=True, slots=True)
class ExperimentTrial:
    """One trial of an experiment: its condition, its data, and a label for messages."""

    condition: str
    spec: TrialSpec
    label: str


@dataclass(frozen=True, slots=True)
class Experiment:
    """A validated experiment.

    Attributes:
        trials: in file order. discard_strides: first and last N strides of each trial
            left out. emg_mean_window_s: moving-mean window of the EMG envelope, s.
        compare: (A, B) for the differences B − A, or None. title: for the plots.
    """

    trials: tuple[ExperimentTrial, ...]
    discard_strides: int = SEED_DISCARD_STRIDES
    emg_mean_window_s: float = DEFAULT_MEAN_WINDOW_S
    compare: tuple[str, ...] | None = None
    title: str = "gait analysis"

    def __post_init__(self) -> None:
        if not self.trials:
            raise ExperimentError("trial: an experiment needs at least one [[trial]]")
        if not 0 <= self.discard_strides <= 10_000:
            raise ExperimentError(
                f"discard_strides = {self.discard_strides}: allowed range is 0-10000"
            )
        low, high = 0.01, 60.0
        if not low <= self.emg_mean_window_s <= high:
            raise ExperimentError(
                f"emg_mean_window_s = {self.emg_mean_window_s!r}: allowed range is "
                f"{low:g}-{high:g} s"
            )
        names = self.conditions
        if self.compare is not None and (
            len(self.compare) != 2
            or self.compare[0] == self.compare[1]
            or any(c not in names for c in self.compare)
        ):
            raise ExperimentError(
                f"compare = {list(self.compare)!r}: give two different conditions of the "
                f"trials: {', '.join(names)}"
            )
        for name in names:
            mine = [t for t in self.trials if t.condition == name]
            first = _variables(mine[0].spec)
            for other in mine[1:]:
                if _variables(other.spec) != first:
                    raise ExperimentError(
                        f"{other.label}: condition {name!r} needs the same angles and emg in "
                        f"every trial ({', '.join(first)} in {mine[0].label}; "
                        f"{', '.join(_variables(other.spec))} here)"
                    )

    @property
    def conditions(self) -> tuple[str, ...]:
        """Condition names in the order they first appear."""
        return tuple(dict.fromkeys(t.condition for t in self.trials))


def _variables(spec: TrialSpec) -> tuple[str, ...]:
    return (*spec.angles, *spec.emg)


def _format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = e["loc"]
        where = "".join(f"[{p + 1}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
        if e["type"] == "extra_forbidden":
            model = TrialSection if loc and loc[0] == "trial" else ExperimentFile
            lines.append(f"{where}: unknown key; allowed here: {', '.join(model.model_fields)}")
        elif e["type"] == "missing":
            lines.append(f"{where}: missing (required)")
        else:
            lines.append(f"{where}: {e['msg']} (got {e.get('input')!r})")
    return "invalid experiment file:\n  " + "\n  ".join(lines)


def _resolve(base: Path, name: str) -> Path:
    path = Path(name).expanduser()
    return path if path.is_absolute() else base / path


def _maybe(base: Path, name: str | None) -> Path | None:
    return None if name is None else _resolve(base, name)


def build_experiment(raw: Mapping[str, Any], base_dir: Path) -> Experiment:
    """Validate a parsed experiment file (paths relative to ``base_dir``).

    Raises:
        ExperimentError: anything malformed; the message names the field (``trial[2].emg``).
    """
    try:
        doc = ExperimentFile.model_validate(dict(raw))
    except ValidationError as err:
        raise ExperimentError(_format_validation_error(err)) from None
    trials = []
    for i, t in enumerate(doc.trial, start=1):
        label = f"trial[{i}] ({Path(t.file).name})"
        try:
            spec = TrialSpec(
                path=_resolve(base_dir, t.file),
                angles=t.angles,
                emg=t.emg,
                time_column=t.time_column,
                sample_rate_hz=t.sample_rate_hz,
                stride_time_s=t.stride_time_s,
                emg_path=_maybe(base_dir, t.emg_file),
                emg_time_column=t.emg_time_column,
                emg_sample_rate_hz=t.emg_sample_rate_hz,
                events_path=_maybe(base_dir, t.events_file),
                side=t.side,
            )
        except ConfigError as err:
            raise ExperimentError(f"trial[{i}].{err}") from None
        trials.append(ExperimentTrial(t.condition, spec, label))
    compare = None if doc.compare is None else tuple(doc.compare)
    return Experiment(
        tuple(trials),
        doc.discard_strides,
        doc.emg_mean_window_s,
        compare,
        doc.title or "gait analysis",
    )


def load_experiment(path: Path) -> Experiment:
    """Read and validate an experiment TOML file.

    Raises:
        ExperimentError: an unreadable or malformed file.
    """
    try:
        raw = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise ExperimentError(f"{path}: cannot be read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise ExperimentError(f"{path}: not valid TOML ({err})") from err
    return build_experiment(raw, Path(path).resolve().parent)


# -- analysis ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TrialOutcome:
    """What one trial gave.

    Attributes:
        label: ``trial[i] (file)``. condition: its condition.
        strides_from: ``"events"``, ``"file"`` or ``"hip"``.
        heel_strikes: heel strikes inside the recording.
        selection: the strides found, discarded, rejected and kept.
    """

    label: str
    condition: str
    strides_from: str
    heel_strikes: int
    selection: StrideSelection


@dataclass(frozen=True, slots=True, eq=False)
class ConditionResult:
    """One condition: its strides and a profile per variable.

    Attributes:
        strides: strides kept over its trials. profiles: variable -> profile (angles in
            degrees, EMG normalised). groups: variable -> ``"angles"`` or ``"emg"``.
    """

    strides: int
    profiles: Mapping[str, Profile]
    groups: Mapping[str, str]


@dataclass(frozen=True, slots=True, eq=False)
class GaitLabResult:
    """A whole experiment analysed.

    Attributes:
        experiment: what was analysed. conditions: name -> result, in file order.
        trials: per trial, in file order. differences: variable -> B − A for the compared
            conditions (empty without ``compare``; only variables both have).
    """

    experiment: Experiment
    conditions: Mapping[str, ConditionResult]
    trials: tuple[TrialOutcome, ...]
    differences: Mapping[str, Difference]


def _heel_strikes(rec: Recording, trial: ExperimentTrial) -> tuple[float, ...]:
    if rec.heel_strikes_s is not None:
        return rec.heel_strikes_s
    if rec.angles is None or "hip" not in rec.angles.values:
        raise ExperimentError(
            f"{trial.label}: heel strikes need an events_file or a hip angle "
            '(angles = { hip = "..." })'
        )
    return heel_strikes_from_hip(rec.angles.t_s, rec.angles.values["hip"])


def analyse(experiment: Experiment, progress: Progress | None = None) -> GaitLabResult:
    """Import every trial, find and keep its strides, and build the profiles.

    Args:
        experiment: the trials and settings.
        progress: called with (trials done, trials) after each trial is imported.

    Raises:
        ExperimentError: a trial without events and without a hip angle.
        DataError: a bad file (the message names it and the column), or a condition left
            with no stride.
    """
    n = len(experiment.trials)
    recordings: list[Recording] = []
    outcomes: list[TrialOutcome] = []
    envelopes: dict[str, list[NDArray[np.float64]]] = {}
    for i, trial in enumerate(experiment.trials):
        rec = read_recording(trial.spec)
        strikes = _heel_strikes(rec, trial)
        start, end = rec.span_s
        selection = select_strides(strikes, start, end, experiment.discard_strides)
        inside = sum(start <= h <= end for h in strikes)
        outcomes.append(
            TrialOutcome(trial.label, trial.condition, trial.spec.strides_from, inside, selection)
        )
        if rec.emg is not None:
            for muscle, raw in rec.emg.values.items():
                envelopes.setdefault(muscle, []).append(
                    emg_envelope(raw, rec.emg.rate_hz, experiment.emg_mean_window_s)
                )
        recordings.append(rec)
        if progress is not None:
            progress(i + 1, n)
    normalised = {m: iter(e) for m, e in normalise_to_max(envelopes).items()}
    cycles: dict[str, dict[str, list[NDArray[np.float64]]]] = {}
    groups: dict[str, dict[str, str]] = {}
    for trial, rec, outcome in zip(experiment.trials, recordings, outcomes, strict=True):
        mine = cycles.setdefault(trial.condition, {})
        kinds = groups.setdefault(trial.condition, {})
        bounds = outcome.selection.bounds_s
        if rec.angles is not None:
            for name, y in rec.angles.values.items():
                mine.setdefault(name, []).append(
                    resample_strides(rec.angles.t_s, y, bounds, closed=rec.closed)
                )
                kinds[name] = ANGLES
        if rec.emg is not None:
            for muscle in rec.emg.values:
                env = next(normalised[muscle])
                mine.setdefault(muscle, []).append(resample_strides(rec.emg.t_s, env, bounds))
                kinds[muscle] = EMG
    conditions = {}
    for name in experiment.conditions:
        strides = sum(o.selection.kept for o in outcomes if o.condition == name)
        if strides == 0:
            detail = "; ".join(
                f"{o.label}: {o.heel_strikes} heel strikes ({o.strides_from}), "
                f"{o.selection.found} strides, {o.selection.discarded} discarded, "
                f"{o.selection.rejected} rejected"
                for o in outcomes
                if o.condition == name
            )
            raise DataError(
                f"condition {name!r}: no stride kept (discard_strides = "
                f"{experiment.discard_strides}); {detail}"
            )
        profiles = {v: Profile.of(np.vstack(c)) for v, c in cycles[name].items()}
        conditions[name] = ConditionResult(
            strides, MappingProxyType(profiles), MappingProxyType(groups[name])
        )
    differences: dict[str, Difference] = {}
    if experiment.compare is not None:
        a, b = (conditions[c] for c in experiment.compare)
        for var, pa in a.profiles.items():
            if var in b.profiles:
                differences[var] = Difference.between(pa, b.profiles[var])
    return GaitLabResult(
        experiment, MappingProxyType(conditions), tuple(outcomes), MappingProxyType(differences)
    )
