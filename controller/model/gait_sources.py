"""The packaged reference subjects by name: which file holds what (no NumPy needed).

Kept apart from :mod:`controller.model.gait` so that naming them (the command line's help,
scenario validation) does not import the numerical code.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Source:
    """Where one dataset's columns are and what the data README says about its walking."""

    filename: str
    angle_mean_columns: tuple[str, str, str]
    angle_sd_columns: tuple[str, str, str]
    vertical_grf_column: str
    vertical_grf_unit: str
    speed_m_s: float
    stride_time_s: float


SOURCES: dict[str, Source] = {
    "falisse2019": Source(
        filename="falisse2019_subject1_gaitcycle_mean_std.csv",
        angle_mean_columns=(
            "hip_flexion_deg_mean",
            "knee_flexion_deg_mean",
            "ankle_dorsiflexion_deg_mean",
        ),
        angle_sd_columns=(
            "hip_flexion_deg_std",
            "knee_flexion_deg_std",
            "ankle_dorsiflexion_deg_std",
        ),
        vertical_grf_column="grf_vertical_pctBW_mean",
        vertical_grf_unit="%BW",
        speed_m_s=1.24,
        stride_time_s=1.11,
    ),
    "dorschky2019": Source(
        filename="dorschky2019_P01_normwalking_mean_sd.csv",
        angle_mean_columns=(
            "hip_flexion_r_deg_mean",
            "knee_flexion_r_deg_mean",
            "ankle_dorsiflexion_r_deg_mean",
        ),
        angle_sd_columns=(
            "hip_flexion_r_deg_sd",
            "knee_flexion_r_deg_sd",
            "ankle_dorsiflexion_r_deg_sd",
        ),
        vertical_grf_column="GRF_y_r_BW_mean",
        vertical_grf_unit="BW",
        speed_m_s=1.29,
        stride_time_s=1.2135,
    ),
}

DATASETS: tuple[str, ...] = tuple(SOURCES)
"""Names accepted by :func:`load_normative_cycle` and :meth:`GaitReference.from_dataset`."""

ANGLE_ONLY_SOURCES: dict[str, tuple[str, str]] = {
    "opensim-normal-gait": ("opensim_normal_gait_tutorial4.csv", "hip_flexion_r_deg"),
}
"""Subjects with angles only (file, hip column): no stride time, speed or GRF."""

HIP_CURVE_DATASETS: tuple[str, ...] = DATASETS + tuple(ANGLE_ONLY_SOURCES)
"""Every packaged reference subject's hip curve (:func:`controller.model.gait.reference_hip_curve`)."""
