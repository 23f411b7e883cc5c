"""One telemetry frame per control tick: what the recorder stores and the dashboard draws.

Both the simulator and the real-time loop produce these; ``sessions`` records them and the
backend streams them. A frame packs into a flat float32 vector (:meth:`TelemetryFrame.pack`)
so a second of 200 Hz telemetry is one compact array.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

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
    "stiffness_driver",
)
"""Per-joint fields, three values each (hip, knee, ankle), model convention.
``stiffness_driver`` is :func:`driver_code` of the tick (last, so older layouts are a prefix)."""

DRIVER_CODES: dict[tuple[str, int], int] = {
    ("tracking", 1): 1,
    ("tracking", -1): -1,
    ("effort", 1): 2,
    ("effort", -1): -2,
}
"""The cost term that moved a joint's stiffness this tick and which way, as one number: the
sign is the direction (+ stiffer, - softer), 1 the tracking term, 2 the effort term; 0 held
(or a controller that explains nothing)."""


def driver_code(explanation: object | None) -> NDArray[np.float64]:
    """Per joint, :data:`DRIVER_CODES` of a controller's explanation of the tick (the MPC's
    :class:`~controller.control.mpc.MpcExplanation`); zeros where there is none."""
    if explanation is None:
        return np.zeros(3)
    drivers = getattr(explanation, "driver", None)
    signs = getattr(explanation, "stiffness_change_sign", None)
    if drivers is None or signs is None:
        return np.zeros(3)
    return np.array(
        [DRIVER_CODES.get((d, int(s)), 0) for d, s in zip(drivers, signs, strict=True)], float
    )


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
    stiffness_driver: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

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
