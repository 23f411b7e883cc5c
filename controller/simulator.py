"""The patient + exoskeleton simulator of seed 002 chapter 5, swing phase by swing phase.

Each step simulates one swing phase, from toe-off (the leg starts on the reference) to heel
strike, at the control rate (200 Hz). Between two ticks the robot's torque is held (zero-order
hold, as a drive does) while the leg, the patient's muscles and the passive joints evolve
continuously under RK4 with ``substeps`` sub-steps per tick:

    H(q) q'' + C(q, q') q' + G(q) = tau_robot + tau_passive + tau_user          (6.7)

* ``tau_user``: the patient's impedance, drawn for this step (:mod:`controller.patient`);
* ``tau_passive``: springs and dampers of the exoskeleton's passive joints;
* ``tau_robot``: the controller's command, masked to the active joints, clipped to the torque
  limit, delivered by an ideal torque source or by the rSEA model (:mod:`controller.actuator`).

The controller sees only measured signals: angles with seeded Gaussian encoder noise and a
causally filtered velocity (:class:`controller.filters.VelocityFilter`). The reference is the
same every step, so it is sampled once on the grid of RK4 stage times and reused.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from controller.actuator import Actuator, IdealTorqueSource, SeaParameters, SeriesElasticActuator
from controller.anthropometry import Subject, leg_parameters
from controller.controllers import Controller
from controller.dynamics import LegModel
from controller.errors import ConfigError, ExotutorError
from controller.exoskeleton import Exoskeleton
from controller.filters import VelocityFilter
from controller.gait import GaitReference, ReferenceSample
from controller.integrators import Derivative, rk4_step
from controller.patient import Patient, StepImpedance
from controller.types import JointState, StepRecord

ACTUATORS = ("ideal", "rsea")
INTEGRATORS = ("rk4", "scipy")
"""``rk4``: fixed sub-steps (fast, the default); ``scipy``: ``solve_ivp`` (RK45, rtol 1e-8)
between ticks, the accuracy reference for researchers and tests."""


class ControllerOutputError(ExotutorError, ArithmeticError):
    """A controller produced a non-finite torque: the joint is stopped, the run aborted."""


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
        if not (1 <= self.substeps <= 100):
            raise ConfigError(f"substeps = {self.substeps}: allowed range is 1-100")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def ticks_per_step(self) -> int:
        return max(2, round(self.gait.swing_duration_s * self.control_rate_hz))


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """Every tick of every simulated swing phase. Arrays are (steps, ticks, 3) unless noted.

    ``q_rad``/``qd_rad_s`` are the true state; ``q_measured_rad``/``qd_measured_rad_s`` what the
    controller saw. Torques are N m in the model convention; ``tau_robot_nm`` is what reached
    the joint (actuator output plus passive springs), ``tau_command_nm`` what was commanded.
    """

    setup: SimulationSetup
    controller_kind: str
    t_s: NDArray[np.float64]  # (steps, ticks): time of the session, stance included
    phase: NDArray[np.float64]  # (ticks,)
    subphase: NDArray[np.int8]  # (ticks,)
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    q_measured_rad: NDArray[np.float64]
    qd_measured_rad_s: NDArray[np.float64]
    q_desired_rad: NDArray[np.float64]  # (ticks, 3)
    qd_desired_rad_s: NDArray[np.float64]  # (ticks, 3)
    tau_user_nm: NDArray[np.float64]
    tau_robot_nm: NDArray[np.float64]
    tau_command_nm: NDArray[np.float64]
    robot_stiffness_nm_per_rad: NDArray[np.float64]
    patient_stiffness_nm_per_rad: NDArray[np.float64]  # (steps, 3, 2) drawn per step
    patient_damping_nms_per_rad: NDArray[np.float64]  # (steps, 3, 2)
    saturated_ticks: int
    wall_time_s: float

    @property
    def steps(self) -> int:
        return self.q_rad.shape[0]

    @property
    def simulated_time_s(self) -> float:
        """Walking time the run stands for (whole strides, stance included)."""
        return self.steps * self.setup.gait.stride_time_s


ProgressCallback = Callable[[int, int], None]


class Simulator:
    """Runs one controller against one simulated patient for a number of steps."""

    def __init__(self, setup: SimulationSetup, controller: Controller) -> None:
        self.setup = setup
        self.controller = controller
        exo = setup.exoskeleton
        self.leg = LegModel(leg_parameters(setup.subject, exo.links, exo.worn_segments))
        self._active = exo.active_mask
        self.actuator: Actuator = (
            SeriesElasticActuator(self._active, setup.sea)
            if setup.actuator == "rsea"
            else IdealTorqueSource()
        )
        seeds = np.random.SeedSequence(setup.seed).spawn(2)
        self._patient_rng = np.random.default_rng(seeds[0])
        self._noise_rng = np.random.default_rng(seeds[1])
        self._build_reference_grid()

    # -- the reference, sampled once at every RK4 stage time of a swing phase ---------------

    def _build_reference_grid(self) -> None:
        s = self.setup
        n = s.ticks_per_step
        self._h = s.dt_s / s.substeps
        halves = 2 * s.substeps * n + 1  # stage times are multiples of h/2
        t_grid = np.arange(halves) * (0.5 * self._h)
        phase = s.gait.toe_off_phase + t_grid / s.gait.stride_time_s
        q_d, qd_d, qdd_d = s.gait.sample_many(np.minimum(phase, 1.0 - 1e-12))
        self._grid_q = q_d
        self._grid_sub = np.where(phase < s.gait.subphase_split_phase, 1, 2).astype(np.int8)
        tick = np.arange(n) * 2 * s.substeps
        self._tick_phase = phase[tick]
        self._tick_sub = self._grid_sub[tick]
        self._tick_refs = [
            ReferenceSample(float(phase[i]), int(self._grid_sub[i]), q_d[i], qd_d[i], qdd_d[i])
            for i in tick
        ]

    # -- running -----------------------------------------------------------------------------

    def run(self, steps: int, progress: ProgressCallback | None = None) -> SimulationResult:
        """Simulate ``steps`` swing phases; ``progress(done, total)`` is called after each.

        Raises:
            ConfigError: ``steps`` outside 1-100000.
            ControllerOutputError: the controller returned a non-finite torque.
        """
        if not (1 <= steps <= 100_000):
            raise ConfigError(f"steps = {steps}: allowed range is 1-100000")
        s = self.setup
        n = s.ticks_per_step
        shape = (steps, n, 3)
        log = {
            name: np.zeros(shape)
            for name in (
                "q",
                "qd",
                "q_meas",
                "qd_meas",
                "tau_user",
                "tau_robot",
                "tau_cmd",
                "k_robot",
            )
        }
        k_patient = np.zeros((steps, 3, 2))
        b_patient = np.zeros((steps, 3, 2))
        saturated = 0
        started = time.perf_counter()
        self.controller.reset()
        for step in range(steps):
            impedance = self.setup.patient.draw(self._patient_rng, self._active)
            k_patient[step] = impedance.stiffness_nm_per_rad
            b_patient[step] = impedance.damping_nms_per_rad
            saturated += self._run_step(step, impedance, {k: v[step] for k, v in log.items()})
            if progress is not None:
                progress(step + 1, steps)
        t0 = s.gait.toe_off_phase * s.gait.stride_time_s
        t_s = np.arange(steps)[:, None] * s.gait.stride_time_s + t0 + np.arange(n)[None, :] * s.dt_s
        ticks = np.arange(n) * 2 * s.substeps
        _, qd_ref, _ = s.gait.sample_many(self._tick_phase)
        return SimulationResult(
            setup=s,
            controller_kind=self.controller.kind,
            t_s=t_s,
            phase=self._tick_phase.copy(),
            subphase=self._tick_sub.copy(),
            q_rad=log["q"],
            qd_rad_s=log["qd"],
            q_measured_rad=log["q_meas"],
            qd_measured_rad_s=log["qd_meas"],
            q_desired_rad=self._grid_q[ticks].copy(),
            qd_desired_rad_s=qd_ref,
            tau_user_nm=log["tau_user"],
            tau_robot_nm=log["tau_robot"],
            tau_command_nm=log["tau_cmd"],
            robot_stiffness_nm_per_rad=log["k_robot"],
            patient_stiffness_nm_per_rad=k_patient,
            patient_damping_nms_per_rad=b_patient,
            saturated_ticks=saturated,
            wall_time_s=time.perf_counter() - started,
        )

    def _run_step(self, step: int, impedance: StepImpedance, log: dict[str, NDArray]) -> int:
        """One swing phase; fills this step's rows of ``log``; returns the saturated ticks."""
        s = self.setup
        dt, h, sub = s.dt_s, self._h, s.substeps
        leg, exo, actuator, active = self.leg, s.exoskeleton, self.actuator, self._active
        grid_q, grid_sub = self._grid_q, self._grid_sub
        limit = s.torque_limit_nm
        noise_rad = math.radians(s.sensors.angle_noise_std_deg)
        first = self._tick_refs[0]
        x = np.concatenate(
            [first.q_rad, first.qd_rad_s, actuator.initial_state(first.q_rad, first.qd_rad_s)]
        )
        velocity = VelocityFilter(s.sensors.velocity_cutoff_hz, dt)
        velocity.reset(first.q_rad, first.qd_rad_s)
        tau_cmd = np.zeros(3)
        half_h = 0.5 * h

        gait = s.gait

        def reference_q(t: float) -> tuple[NDArray[np.float64], int]:
            """The patient's target at time ``t`` into swing: tabulated at RK4 stage times."""
            pos = t / half_h
            i = round(pos)
            if abs(pos - i) < 1e-6:
                return grid_q[i], int(grid_sub[i])
            phase = gait.toe_off_phase + t / gait.stride_time_s
            return gait.sample(phase).q_rad, 1 if phase < gait.subphase_split_phase else 2

        def derivative(t: float, xs: NDArray[np.float64]) -> NDArray[np.float64]:
            q, qd = xs[:3], xs[3:6]
            q_target, subphase = reference_q(t)
            tau_user = impedance.torque(subphase, q, qd, q_target)
            d_act, tau_act = actuator.derivative(xs[6:], q, qd, tau_cmd)
            tau = tau_act + exo.passive_torque(q, qd) + tau_user
            return np.concatenate([qd, leg.forward_dynamics(q, qd, tau), d_act])

        advance = self._advance_scipy if s.integrator == "scipy" else self._advance_rk4
        self.controller.begin_step(step)
        saturated = 0
        t_session = step * s.gait.stride_time_s + s.gait.toe_off_phase * s.gait.stride_time_s
        for k, ref in enumerate(self._tick_refs):
            q, qd = x[:3], x[3:6]
            q_meas = q + self._noise_rng.normal(0.0, noise_rad, 3) if noise_rad > 0 else q.copy()
            qd_meas = velocity.update(q_meas) if k > 0 else first.qd_rad_s.copy()
            state = JointState(t_session + k * dt, q_meas, qd_meas)
            command = np.asarray(self.controller.step(state, ref, dt), dtype=float)
            if command.shape != (3,) or not np.all(np.isfinite(command)):
                raise ControllerOutputError(
                    f"controller {self.controller.kind!r} returned torque {command!r} at step "
                    f"{step}, tick {k}: a finite torque per joint is required; joint stopped"
                )
            command = np.where(active, command, 0.0)
            clipped = np.clip(command, -limit, limit)
            saturated += bool(np.any(clipped != command))
            tau_cmd = clipped
            _, tau_act = actuator.derivative(x[6:], q, qd, tau_cmd)
            log["q"][k] = q
            log["qd"][k] = qd
            log["q_meas"][k] = q_meas
            log["qd_meas"][k] = qd_meas
            log["tau_cmd"][k] = tau_cmd
            log["tau_robot"][k] = tau_act + exo.passive_torque(q, qd)
            log["tau_user"][k] = impedance.torque(ref.subphase, q, qd, ref.q_rad)
            log["k_robot"][k] = np.where(active, self.controller.stiffness_nm_per_rad, 0.0)
            x = advance(derivative, k * dt, x)
        self.controller.end_step(
            StepRecord(
                index=step,
                t_s=t_session + np.arange(len(self._tick_refs)) * dt,
                phase=self._tick_phase.copy(),
                subphase=self._tick_sub.copy(),
                q_rad=log["q_meas"].copy(),
                qd_rad_s=log["qd_meas"].copy(),
                q_desired_rad=self._grid_q[:: 2 * sub][: len(self._tick_refs)].copy(),
                tau_robot_nm=log["tau_robot"].copy(),
            )
        )
        return saturated

    def _advance_rk4(self, f: Derivative, t0: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """One control period by ``substeps`` RK4 steps."""
        h = self._h
        for j in range(self.setup.substeps):
            x = rk4_step(f, t0 + j * h, x, h)
        return x

    def _advance_scipy(
        self, f: Derivative, t0: float, x: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """One control period by SciPy's adaptive RK45 (the reference integrator)."""
        sol = solve_ivp(f, (t0, t0 + self.setup.dt_s), x, method="RK45", rtol=1e-8, atol=1e-10)
        if not sol.success:
            raise ExotutorError(f"solve_ivp failed at t = {t0:.4f} s: {sol.message}")
        return sol.y[:, -1]
