"""Writing a simulation's full time series to ``.npz`` or ``.csv``.

Both formats carry the same columns, one row per control tick: time, step, gait phase (%),
sub-phase, and for each joint the true, desired and measured angle and velocity and the
patient's, robot's and commanded torques, and the robot's stiffness. Angles are **clinical
degrees** (hip flexion, knee flexion, ankle dorsiflexion +), velocities deg/s, torques N m with
the clinical sign (positive in the direction of the positive angle); see
:mod:`controller.model.conventions`. The model-convention radians are in the ``.npz`` too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS, model_rad_to_clinical_deg, model_rate_to_clinical
from controller.system.result import SimulationResult

EXPORT_FORMATS = (".npz", ".csv")


def time_series_columns(result: SimulationResult) -> dict[str, NDArray[np.float64]]:
    """The run flattened to named columns of one value per tick."""
    steps, ticks, _ = result.q_rad.shape

    def flat(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.broadcast_to(x, (steps, ticks, 3)).reshape(-1, 3)

    q_d = np.broadcast_to(result.q_desired_rad, result.q_rad.shape)
    qd_d = np.broadcast_to(result.qd_desired_rad_s, result.q_rad.shape)
    angles = {
        "deg": model_rad_to_clinical_deg(flat(result.q_rad)),
        "ref_deg": model_rad_to_clinical_deg(flat(q_d)),
        "measured_deg": model_rad_to_clinical_deg(flat(result.q_measured_rad)),
    }
    rates = {
        "vel_deg_s": np.rad2deg(model_rate_to_clinical(flat(result.qd_rad_s))),
        "ref_vel_deg_s": np.rad2deg(model_rate_to_clinical(flat(qd_d))),
        "measured_vel_deg_s": np.rad2deg(model_rate_to_clinical(flat(result.qd_measured_rad_s))),
        "tau_user_nm": model_rate_to_clinical(flat(result.tau_user_nm)),
        "tau_robot_nm": model_rate_to_clinical(flat(result.tau_robot_nm)),
        "tau_command_nm": model_rate_to_clinical(flat(result.tau_command_nm)),
        "robot_stiffness_nm_per_rad": flat(result.robot_stiffness_nm_per_rad),
    }
    columns: dict[str, NDArray[np.float64]] = {
        "t_s": result.t_s.reshape(-1),
        "step": np.repeat(np.arange(steps), ticks).astype(float),
        "phase_pct": np.tile(result.phase * 100.0, steps),
        "subphase": np.tile(result.subphase, steps).astype(float),
    }
    for suffix, values in {**angles, **rates}.items():
        for i, joint in enumerate(JOINTS):
            columns[f"{joint}_{suffix}"] = values[:, i]
    return columns


def write_time_series(result: SimulationResult, path: str | Path) -> Path:
    """Write the run to ``path`` (``.npz`` or ``.csv``, chosen by the suffix).

    Raises:
        ConfigError: another suffix.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise ConfigError(f"--out {path}: the file must end in {' or '.join(EXPORT_FORMATS)}")
    columns = time_series_columns(result)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npz":
        np.savez_compressed(
            path,
            # numpy's stub types **kwds together with ``allow_pickle: bool``: the cast says
            # these are all arrays.
            **cast("dict[str, Any]", columns),
            q_rad=result.q_rad,
            qd_rad_s=result.qd_rad_s,
            q_desired_rad=result.q_desired_rad,
            tau_user_nm=result.tau_user_nm,
            tau_robot_nm=result.tau_robot_nm,
            patient_stiffness_nm_per_rad=result.patient_stiffness_nm_per_rad,
            patient_damping_nms_per_rad=result.patient_damping_nms_per_rad,
        )
    else:
        header = ",".join(columns)
        table = np.column_stack(list(columns.values()))
        np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.6g")
    return path
