"""Gait-lab analysis of recorded trials (seed 002 §3.3; docs/science.md §6): joint angles and EMG,
strides, mean ± SD profiles per condition, and differences between two conditions.

* :mod:`~controller.analysis.recording`: import of a trial (angles, EMG at its own rate,
  heel-strike events), with errors that name the file and the column;
* :mod:`~controller.analysis.emg`: the seed's EMG envelope and its normalisation;
* :mod:`~controller.analysis.strides`: heel strikes, strides kept, resampling to 0-100 %;
* :mod:`~controller.analysis.profiles`: mean ± SD, peak, timing, range, differences;
* :mod:`~controller.analysis.gaitlab`: the TOML experiment and the whole pipeline;
* :mod:`~controller.analysis.report`: summary values, differences, JSON and CSV;
* :mod:`~controller.analysis.plots`: the figures (like seed 002 Figs. 10-13).
"""

from __future__ import annotations

from controller.analysis.emg import emg_envelope, moving_mean, normalise_to_max
from controller.analysis.gaitlab import (
    Experiment,
    ExperimentError,
    GaitLabResult,
    analyse,
    build_experiment,
    load_experiment,
)
from controller.analysis.profiles import Difference, Profile
from controller.analysis.recording import Recording, TrialSpec, read_heel_strikes, read_recording
from controller.analysis.report import summary
from controller.analysis.strides import (
    CYCLE_PCT,
    heel_strikes_from_hip,
    resample_strides,
    select_strides,
)

__all__ = [
    "CYCLE_PCT",
    "Difference",
    "Experiment",
    "ExperimentError",
    "GaitLabResult",
    "Profile",
    "Recording",
    "TrialSpec",
    "analyse",
    "build_experiment",
    "emg_envelope",
    "heel_strikes_from_hip",
    "load_experiment",
    "moving_mean",
    "normalise_to_max",
    "read_heel_strikes",
    "read_recording",
    "resample_strides",
    "select_strides",
    "summary",
]
