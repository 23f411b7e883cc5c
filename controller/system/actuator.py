"""How a commanded torque reaches the joint: an ideal source, or the knee's rotary SEA.

The rSEA (seed 002 §6.2, Fig. 25) puts a torsion spring ``K_s`` between the gearmotor and
the joint; joint torque is ``K_s (theta_m - q)``, so the spring is also the torque sensor.
Its inner torque loop is a PD on the spring torque,

    tau_m = (1 + k_p) tau_cmd - k_p tau_s - D (theta_m' - q')

with ``k_p`` and ``D`` placed from a torque bandwidth ``f_b`` and damping ratio 0.7 for the
motor inertia ``J_m`` against the spring (joint held still): ``k_p = J_m (2 pi f_b)^2 / K_s - 1``,
``D = 2 * 0.7 * (2 pi f_b) J_m``. At rest the spring torque equals the command. The motor
torque saturates at the drive's limit, which is what makes a real SEA lag a fast command.

Defaults (our choice, typical of a knee rSEA): ``K_s`` 104 N m/rad, reflected motor inertia
0.1 kg m^2, viscous friction 0.5 N m s/rad, bandwidth 20 Hz, motor torque limit 60 N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.validation import check_ranges

Vector = NDArray[np.float64]


class Actuator(Protocol):
    """Torque path from the controller's command to the joint, with its own states."""

    n_states: int

    def initial_state(self, q_rad: Vector, qd_rad_s: Vector) -> Vector:
        """Actuator states at rest against the joint at (q, q')."""
        ...

    def derivative(
        self, x: Vector, q_rad: Vector, qd_rad_s: Vector, tau_cmd_nm: Vector
    ) -> tuple[Vector, Vector]:
        """(d x / dt, joint torque in N m) for the actuator states ``x``."""
        ...


class IdealTorqueSource:
    """The commanded torque appears at the joint at once (the seed's simulations)."""

    n_states = 0
    _empty = np.zeros(0)

    def initial_state(self, q_rad: Vector, qd_rad_s: Vector) -> Vector:
        return self._empty

    def derivative(
        self, x: Vector, q_rad: Vector, qd_rad_s: Vector, tau_cmd_nm: Vector
    ) -> tuple[Vector, Vector]:
        return self._empty, tau_cmd_nm


@dataclass(frozen=True, slots=True)
class SeaParameters:
    """Parameters of a rotary series elastic actuator (per joint)."""

    spring_nm_per_rad: float = 104.0
    motor_inertia_kg_m2: float = 0.1
    motor_friction_nms_per_rad: float = 0.5
    bandwidth_hz: float = 20.0
    motor_torque_limit_nm: float = 60.0

    def __post_init__(self) -> None:
        check_ranges(
            "actuator",
            self,
            {
                "spring_nm_per_rad": (1.0, 10_000.0),
                "motor_inertia_kg_m2": (1e-4, 10.0),
                "motor_friction_nms_per_rad": (0.0, 50.0),
                "bandwidth_hz": (0.5, 200.0),
                "motor_torque_limit_nm": (1.0, 500.0),
            },
        )
        if self.torque_gain < 0.0:
            raise ConfigError(
                f"actuator.bandwidth_hz = {self.bandwidth_hz}: too low for this spring and motor "
                f"(needs at least {math.sqrt(self.spring_nm_per_rad / self.motor_inertia_kg_m2) / (2 * math.pi):.1f} Hz)"
            )

    @property
    def torque_gain(self) -> float:
        """k_p of the inner torque loop."""
        wb = 2.0 * math.pi * self.bandwidth_hz
        return self.motor_inertia_kg_m2 * wb**2 / self.spring_nm_per_rad - 1.0

    @property
    def torque_damping(self) -> float:
        """D of the inner torque loop (N m s/rad)."""
        return 2.0 * 0.7 * 2.0 * math.pi * self.bandwidth_hz * self.motor_inertia_kg_m2


class SeriesElasticActuator:
    """rSEAs on the joints of ``mask``; other joints get no torque from it.

    States: motor angle and velocity for each of the three joints (6 values, joint-side units:
    the gear ratio is folded into the parameters).
    """

    n_states = 6

    def __init__(self, mask: NDArray[np.bool_], params: SeaParameters | None = None) -> None:
        self.params = params or SeaParameters()
        self._mask = np.asarray(mask, dtype=bool)
        self._kp = self.params.torque_gain
        self._d = self.params.torque_damping

    def initial_state(self, q_rad: Vector, qd_rad_s: Vector) -> Vector:
        return np.concatenate([q_rad, qd_rad_s])

    def derivative(
        self, x: Vector, q_rad: Vector, qd_rad_s: Vector, tau_cmd_nm: Vector
    ) -> tuple[Vector, Vector]:
        p = self.params
        theta_m, omega_m = x[:3], x[3:]
        tau_spring = p.spring_nm_per_rad * (theta_m - q_rad)
        tau_motor = (
            (1.0 + self._kp) * tau_cmd_nm - self._kp * tau_spring - self._d * (omega_m - qd_rad_s)
        )
        tau_motor = np.clip(tau_motor, -p.motor_torque_limit_nm, p.motor_torque_limit_nm)
        accel = (
            tau_motor - p.motor_friction_nms_per_rad * omega_m - tau_spring
        ) / p.motor_inertia_kg_m2
        accel = np.where(self._mask, accel, 0.0)
        omega = np.where(self._mask, omega_m, qd_rad_s)
        return np.concatenate([omega, accel]), np.where(self._mask, tau_spring, 0.0)
