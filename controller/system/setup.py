"""What a run is made of, except the controller: subject, exoskeleton, gait, patient, sensors,
actuator, torque limit, control rate and integrator (:class:`SimulationSetup`).

The live path needs only what the description determines, not a simulated world: the leg
model a controller and an estimator use (:meth:`SimulationSetup.leg_model`) and the reference
at every tick of a swing phase (:meth:`SimulationSetup.reference_grid`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.anthropometry import Subject, leg_parameters
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference, ReferenceSample
from controller.system.actuator import SeaParameters
from controller.system.patient import Patient

ACTUATORS = ("ideal", "rsea")
SCHEDULES = ("gait", "swing")
"""``gait``: stance and swing in turn, on the stride time (a session's real clock); ``swing``:
swing phases back to back (the seed's simulations, and every seed table)."""
INTEGRATORS = ("rk4", "scipy")
"""``rk4``: fixed sub-steps (fast, the default); ``scipy``: ``solve_ivp`` (RK45, rtol 1e-8)
between ticks, the accuracy reference for researchers and tests."""


@dataclass(frozen=True, slots=True)
class Sensors:
    """Encoder noise and velocity estimation of the measured signals."""

    angle_noise_std_deg: float = 0.02
    velocity_cutoff_hz: float = 25.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.angle_noise_std_deg <= 5.0):
            raise ConfigError(
                f"sensors.angle_noise_std_deg = {self.angle_noise_std_deg}: allowed range is 0-5"
            )


@dataclass(frozen=True, slots=True)
class ReferenceGrid:
    """The gait reference of one swing phase, sampled at every RK4 stage time (multiples of
    ``h_s / 2``, ``h_s`` the sub-step) and at every tick.

    The simulated leg reads the patient's target from the stage grid; the loop's schedule and
    the controllers' predictions read the tick references, so both see the same numbers.
    """

    h_s: float
    q_rad: NDArray[np.float64]  # (stages, 3)
    subphase: NDArray[np.int8]  # (stages,)
    tick_phase: NDArray[np.float64]  # (ticks,)
    tick_subphase: NDArray[np.int8]  # (ticks,)
    references: list[ReferenceSample]  # one per tick


@dataclass(frozen=True, slots=True)
class SimulationSetup:
    """Everything a run needs except the controller."""

    subject: Subject = field(default_factory=Subject)
    exoskeleton: Exoskeleton = field(default_factory=Exoskeleton)
    gait: GaitReference = field(default_factory=GaitReference.from_dataset)
    patient: Patient = field(default_factory=Patient.from_preset)
    sensors: Sensors = field(default_factory=Sensors)
    actuator: str = "ideal"
    sea: SeaParameters = field(default_factory=SeaParameters)
    torque_limit_nm: float = 60.0
    control_rate_hz: float = 200.0
    substeps: int = 4
    integrator: str = "rk4"
    seed: int = 0
    schedule: str = "swing"
    """What the loop and the simulated plant walk (:data:`SCHEDULES`). The scenario's default
    is ``gait``; a bare set-up keeps the seed's swing-only runs."""

    def __post_init__(self) -> None:
        if self.actuator not in ACTUATORS:
            raise ConfigError(
                f"exoskeleton.actuator = {self.actuator!r}: allowed values are {', '.join(ACTUATORS)}"
            )
        if not (1.0 <= self.torque_limit_nm <= 500.0):
            raise ConfigError(
                f"exoskeleton.torque_limit_nm = {self.torque_limit_nm}: allowed range is 1-500"
            )
        if not (50.0 <= self.control_rate_hz <= 2000.0):
            raise ConfigError(
                f"control_rate_hz = {self.control_rate_hz}: allowed range is 50-2000 Hz"
            )
        if self.integrator not in INTEGRATORS:
            raise ConfigError(
                f"integrator = {self.integrator!r}: allowed values are {', '.join(INTEGRATORS)}"
            )
        if self.schedule not in SCHEDULES:
            raise ConfigError(
                f"schedule = {self.schedule!r}: allowed values are {', '.join(SCHEDULES)}"
            )
        if not (1 <= self.substeps <= 100):
            raise ConfigError(f"substeps = {self.substeps}: allowed range is 1-100")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def ticks_per_step(self) -> int:
        return max(2, round(self.gait.swing_duration_s * self.control_rate_hz))

    @property
    def stance_ticks(self) -> int:
        """Ticks of one stance phase (heel strike to toe-off) at the reference's timing."""
        g = self.gait
        return max(1, round(g.toe_off_phase * g.stride_time_s * self.control_rate_hz))

    @property
    def ticks_per_cycle(self) -> int:
        """Ticks of one gait cycle as the loop walks it: the swing, plus the stance for
        ``schedule = "gait"``."""
        stance = self.stance_ticks if self.schedule == "gait" else 0
        return self.ticks_per_step + stance

    def stance_references(self) -> list[ReferenceSample]:
        """The reference at every tick of a stance phase, heel strike (phase 0) up to, not
        including, toe-off; sub-phase 0. Spread evenly so the stance ends exactly at toe-off,
        where the next swing's first tick starts."""
        n = self.stance_ticks
        phase = self.gait.toe_off_phase * np.arange(n, dtype=np.float64) / n
        q_d, qd_d, qdd_d = self.gait.sample_many(phase)
        return [ReferenceSample(float(phase[i]), 0, q_d[i], qd_d[i], qdd_d[i]) for i in range(n)]

    def leg_model(self) -> LegModel:
        """The leg's dynamics for this subject with the exoskeleton worn."""
        exo = self.exoskeleton
        return LegModel(leg_parameters(self.subject, exo.links, exo.worn_segments))

    def reference_grid(self) -> ReferenceGrid:
        """The reference of one swing phase at every RK4 stage time and every tick."""
        n = self.ticks_per_step
        h = self.dt_s / self.substeps
        halves = 2 * self.substeps * n + 1  # stage times are multiples of h/2
        t_grid = np.arange(halves, dtype=np.float64) * (0.5 * h)
        gait = self.gait
        phase = gait.toe_off_phase + t_grid / gait.stride_time_s
        q_d, qd_d, qdd_d = gait.sample_many(np.minimum(phase, 1.0 - 1e-12))
        sub = np.where(phase < gait.subphase_split_phase, 1, 2).astype(np.int8)
        tick = np.arange(n) * 2 * self.substeps
        return ReferenceGrid(
            h_s=h,
            q_rad=np.ascontiguousarray(q_d, dtype=np.float64),
            subphase=sub,
            tick_phase=phase[tick],
            tick_subphase=sub[tick],
            references=[
                ReferenceSample(float(phase[i]), int(sub[i]), q_d[i], qd_d[i], qdd_d[i])
                for i in tick
            ],
        )
