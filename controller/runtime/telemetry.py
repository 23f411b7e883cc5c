"""One telemetry frame per control tick: what the recorder stores and the dashboard draws.

Both the simulator and the real-time loop produce these; ``sessions`` records them and the
backend streams them. A frame packs into a flat float32 vector (:meth:`TelemetryFrame.pack`)
so a second of 200 Hz telemetry is one compact array.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.system.result import SimulationResult

JOINT_FIELDS: tuple[str, ...] = (
    "q_rad",
    "q_desired_rad",
    "qd_rad_s",
    "tau_command_nm",
    "tau_robot_nm",
    "tau_user_estimate_nm",
    "robot_stiffness_nm_per_rad",
    "robot_damping_nms_per_rad",
)
"""Per-joint fields, three values each (hip, knee, ankle), model convention."""

SCALAR_FIELDS: tuple[str, ...] = ("t_s", "step", "tick", "phase", "subphase")

PACKED_COLUMNS: tuple[str, ...] = SCALAR_FIELDS + tuple(
    f"{name}[{joint}]" for name in JOINT_FIELDS for joint in ("hip", "knee", "ankle")
)
"""Column names of :meth:`TelemetryFrame.pack`, in order."""


@dataclass(frozen=True, slots=True)
class TelemetryFrame:
    """The state of one tick. ``tau_user_estimate_nm`` is NaN where no estimator runs."""

    t_s: float
    step: int
    tick: int
    phase: float
    subphase: int
    q_rad: NDArray[np.float64]
    q_desired_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    tau_command_nm: NDArray[np.float64]
    tau_robot_nm: NDArray[np.float64]
    tau_user_estimate_nm: NDArray[np.float64]
    robot_stiffness_nm_per_rad: NDArray[np.float64]
    robot_damping_nms_per_rad: NDArray[np.float64]

    def pack(self) -> NDArray[np.float32]:
        """A flat float32 vector in the order of :data:`PACKED_COLUMNS`."""
        scalars = [self.t_s, self.step, self.tick, self.phase, self.subphase]
        return np.concatenate(
            [np.asarray(scalars, dtype=np.float32)]
            + [np.asarray(getattr(self, name), dtype=np.float32) for name in JOINT_FIELDS]
        )

    @classmethod
    def unpack(cls, row: NDArray[np.floating]) -> TelemetryFrame:
        """Inverse of :meth:`pack` (float32 precision)."""
        values = np.asarray(row, dtype=np.float64)
        n = len(SCALAR_FIELDS)
        joints = {name: values[n + 3 * i : n + 3 * i + 3] for i, name in enumerate(JOINT_FIELDS)}
        return cls(
            t_s=float(values[0]),
            step=int(values[1]),
            tick=int(values[2]),
            phase=float(values[3]),
            subphase=int(values[4]),
            **joints,
        )


def frames_from_result(result: SimulationResult) -> Iterator[TelemetryFrame]:
    """The frames a simulated session would have streamed, tick by tick.

    The simulator records the measured angles as the controller saw them; the frames carry
    the measured values (what a real loop publishes), not the hidden truth.
    """
    steps, ticks, _ = result.q_rad.shape
    nan3 = np.full(3, np.nan)
    zeros3 = np.zeros(3)
    for s in range(steps):
        for k in range(ticks):
            yield TelemetryFrame(
                t_s=float(result.t_s[s, k]),
                step=s,
                tick=k,
                phase=float(result.phase[k]),
                subphase=int(result.subphase[k]),
                q_rad=result.q_measured_rad[s, k],
                q_desired_rad=result.q_desired_rad[k],
                qd_rad_s=result.qd_measured_rad_s[s, k],
                tau_command_nm=result.tau_command_nm[s, k],
                tau_robot_nm=result.tau_robot_nm[s, k],
                tau_user_estimate_nm=nan3,
                robot_stiffness_nm_per_rad=result.robot_stiffness_nm_per_rad[s, k],
                robot_damping_nms_per_rad=zeros3,
            )
