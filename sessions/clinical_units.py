"""Stored telemetry in the clinical convention, for the exports (MCAP and CSV).

The store keeps each frame as the loop packed it (:data:`PACKED_COLUMNS`): model angles in
rad (hip −1.687 rad standing), model torque signs, ``phase`` a 0–1 fraction, ``t_s`` a
float32. A researcher reads the screen's and the report's units instead, so every export adds
the same block, computed here once:

* ``t_ns``: integer nanoseconds of the loop's clock, ``tick × period``: the loop's time is a
  tick count (``t = k·dt``), and float32 seconds, a few µs off after a minute, are put back
  on that grid (:func:`loop_period_ns`, :func:`loop_time_ns`);
* ``step``, ``tick``, ``subphase`` as integers, ``phase_pct`` (0–100 % of the swing or
  stride, as the dashboard's frames);
* per joint, named as ``exotutor simulate --out`` names them (:mod:`controller.sim.export`):
  ``deg`` and ``ref_deg`` (clinical angles: hip and knee flexion +, ankle dorsiflexion +),
  ``vel_deg_s``, ``tau_command_nm``, ``tau_robot_nm``, ``tau_user_nm`` (N·m, clinical signs:
  + towards flexion/dorsiflexion), ``robot_stiffness_nm_per_rad`` and
  ``robot_damping_nms_per_rad`` (the same in both conventions).

:data:`FIELD_UNITS` describes every field with its unit (the MCAP schemas' descriptions and
``docs/researcher-guide.md`` say the same).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from controller.model.conventions import JOINTS, model_rad_to_clinical_deg, model_rate_to_clinical

SCHEMA_VERSION = 2
"""Version of the exports' layout: 2 added this module's clinical block (version 1 had the
packed model columns only, which every version keeps under their old names)."""

INTEGER_FIELDS = ("step", "tick", "subphase")
"""Counters: written as integers, never ``12.0``."""

SCALAR_UNITS: dict[str, str] = {
    "t_s": "loop time, s since the session's first tick (float32 as stored)",
    "t_ns": "loop time, integer ns: tick count × loop period (the log and publish time)",
    "step": "gait cycle of the assisted leg, integer from 0",
    "tick": "control tick within the current swing or stride, integer",
    "phase": "gait phase, fraction 0–1 (model; see phase_pct)",
    "phase_pct": "gait phase, % (0–100) of the swing or stride, as on the screen",
    "subphase": "0 stance, 1 early swing, 2 late swing (integer)",
}
JOINT_UNITS: dict[str, str] = {
    "deg": "joint angle, degrees, clinical (hip/knee flexion +, ankle dorsiflexion +)",
    "ref_deg": "reference (normal pattern) angle, degrees, clinical",
    "vel_deg_s": "joint angular velocity, deg/s, clinical sign",
    "tau_command_nm": "robot torque commanded, N·m, clinical sign (+ towards flexion)",
    "tau_robot_nm": "robot torque delivered, N·m, clinical sign (+ towards flexion)",
    "tau_user_nm": "patient torque (the estimator's), N·m, clinical sign",
    "robot_stiffness_nm_per_rad": "robot stiffness in force, N·m/rad",
    "robot_damping_nms_per_rad": "robot damping in force, N·m·s/rad",
}
MODEL_UNITS: dict[str, str] = {
    "q_rad": "joint angle, rad, model convention (seed 002 App. A; hip −π/2 hanging)",
    "q_desired_rad": "reference angle, rad, model convention",
    "qd_rad_s": "joint angular velocity, rad/s, model convention",
    "tau_command_nm": "robot torque commanded, N·m, model sign (knee opposite to clinical)",
    "tau_robot_nm": "robot torque delivered, N·m, model sign",
    "tau_user_estimate_nm": "estimated patient torque, N·m, model sign",
    "robot_stiffness_nm_per_rad": "robot stiffness in force, N·m/rad",
    "robot_damping_nms_per_rad": "robot damping in force, N·m·s/rad",
}
"""The stored (packed) per-joint fields, kept in every export under their old names."""

_FROM_MODEL = {  # clinical field → (stored field, how)
    "deg": ("q_rad", "angle"),
    "ref_deg": ("q_desired_rad", "angle"),
    "vel_deg_s": ("qd_rad_s", "rate_deg"),
    "tau_command_nm": ("tau_command_nm", "sign"),
    "tau_robot_nm": ("tau_robot_nm", "sign"),
    "tau_user_nm": ("tau_user_estimate_nm", "sign"),
    "robot_stiffness_nm_per_rad": ("robot_stiffness_nm_per_rad", "same"),
    "robot_damping_nms_per_rad": ("robot_damping_nms_per_rad", "same"),
}


def loop_period_ns(t_s: NDArray[np.floating]) -> int:
    """The loop's period in integer ns, from consecutive frames' times (the most common
    difference, rounded to a whole rate in Hz: 5 000 000 ns at 200 Hz); 5 ms where fewer than
    two frames say."""
    t = np.asarray(t_s, dtype=np.float64)
    d = np.diff(t[np.isfinite(t)])
    d = d[d > 0]
    if d.size == 0:
        return 5_000_000
    rate_hz = max(1, round(1.0 / float(np.median(d))))
    return round(1e9 / rate_hz)


def loop_time_ns(
    t_s: NDArray[np.floating], period_ns: int, before: tuple[float, int] | None = None
) -> NDArray[np.int64]:
    """Integer ns of the loop's clock for stored float32 times.

    Frames come in runs one period apart (a whole session on the gait clock; each swing of a
    seed-style swing-only run): within a run the time is ``start + k × period`` exactly, and a
    run starts on the tick grid (``round(t / period) × period``) where its float32 time lies
    on it to float32 precision, else at its time rounded to the microsecond (a swing-only run
    starts each swing after a stance that is not a whole number of ticks). ``before``: the
    last frame of the previous chunk (its ``t_s`` and ns), so a run goes on across chunks."""
    t = np.asarray(t_s, dtype=np.float64)
    out = np.zeros(t.shape, dtype=np.int64)
    if t.size == 0:
        return out
    gap = np.abs(np.diff(t) * 1e9 - period_ns) > 0.25 * period_ns
    starts = np.flatnonzero(np.concatenate([[True], gap]))
    ends = np.append(starts[1:], t.size)
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        t0 = t[a]
        if not np.isfinite(t0):
            continue
        ulp_ns = float(np.spacing(np.float32(abs(t0)))) * 1e9
        on_grid = round(t0 * 1e9 / period_ns) * period_ns
        start = on_grid if abs(t0 * 1e9 - on_grid) <= 2 * ulp_ns + 1 else round(t0 * 1e6) * 1000
        if (
            a == 0
            and before is not None
            and abs((t0 - before[0]) * 1e9 - period_ns) <= (0.25 * period_ns)
        ):
            start = before[1] + period_ns  # the previous chunk's run goes on
        out[a:b] = max(0, start) + np.arange(b - a, dtype=np.int64) * period_ns
    return out


class LoopClock:
    """:func:`loop_time_ns` over a session's chunks in order (remembers the last frame)."""

    def __init__(self) -> None:
        self.period_ns: int | None = None
        self._last: tuple[float, int] | None = None

    def __call__(self, t_s: NDArray[np.floating]) -> NDArray[np.int64]:
        if self.period_ns is None:  # the loop's period, from its first frames
            self.period_ns = loop_period_ns(t_s)
        ns = loop_time_ns(t_s, self.period_ns, self._last)
        if ns.size:
            self._last = (float(np.asarray(t_s, dtype=np.float64)[-1]), int(ns[-1]))
        return ns


def clinical_block(
    rows: NDArray[np.floating],
    columns: Sequence[str],
    joints: Sequence[str],
    clock: LoopClock,
) -> dict[str, NDArray[np.generic]]:
    """The clinical fields of ``rows`` (frames × packed columns, one stored chunk, chunks in
    order through one ``clock``): ``t_ns``, ``phase_pct`` and ``{joint}_{field}`` for each of
    ``joints`` (float64; counters stay in ``rows``)."""
    index: Mapping[str, int] = {name: i for i, name in enumerate(columns)}
    data = np.asarray(rows, dtype=np.float64)
    out: dict[str, NDArray[np.generic]] = {
        "t_ns": clock(rows[:, index["t_s"]]),
        "phase_pct": 100.0 * data[:, index["phase"]],
    }
    for name, (stored, how) in _FROM_MODEL.items():
        model = np.full((data.shape[0], len(JOINTS)), np.nan)  # frames × (hip, knee, ankle)
        for i, joint in enumerate(JOINTS):
            if (col := index.get(f"{stored}[{joint}]")) is not None:
                model[:, i] = data[:, col]
        if how == "angle":
            clinical = model_rad_to_clinical_deg(model)
        elif how == "rate_deg":
            clinical = np.rad2deg(model_rate_to_clinical(model))
        elif how == "sign":
            clinical = model_rate_to_clinical(model)
        else:
            clinical = model
        for joint in joints:
            out[f"{joint}_{name}"] = clinical[:, JOINTS.index(joint)]
    return out


def clinical_column_names(joints: Sequence[str]) -> list[str]:
    """The clinical block's CSV columns, in order (after the stored columns)."""
    return ["t_ns", "phase_pct"] + [f"{j}_{name}" for j in joints for name in _FROM_MODEL]
