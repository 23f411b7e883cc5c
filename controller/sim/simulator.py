"""The patient + exoskeleton simulator of seed 002 chapter 5, swing phase by swing phase.

Each step simulates one swing phase, from toe-off (the leg starts on the reference) to heel
strike, at the control rate (200 Hz). Between two ticks the robot's torque is held (zero-order
hold, as a drive does) while the leg, the patient's muscles and the passive joints evolve
continuously under RK4 with ``substeps`` sub-steps per tick:

    H(q) q'' + C(q, q') q' + G(q) = tau_robot + tau_passive + tau_user          (6.7)

* ``tau_user``: the patient's impedance, drawn for this step (:mod:`controller.sim.patient`);
* ``tau_passive``: springs and dampers of the exoskeleton's passive joints;
* ``tau_robot``: the controller's command, masked to the active joints, clipped to the torque
  limit, delivered by an ideal torque source or by the rSEA model (:mod:`controller.sim.actuator`).

The controller sees only measured signals: angles with seeded Gaussian encoder noise and a
causally filtered velocity (:class:`controller.sim.filters.VelocityFilter`). The reference is the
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

from controller.control.base import ControlContext, Controller
from controller.errors import ConfigError, ExotutorError
from controller.model.anthropometry import Subject, leg_parameters
from controller.model.conventions import OFFSET_RAD
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference, ReferenceSample
from controller.model.integrators import Derivative, rk4_step
from controller.sim.actuator import (
    Actuator,
    IdealTorqueSource,
    SeaParameters,
    SeriesElasticActuator,
)
from controller.sim.filters import VelocityFilter
from controller.sim.kernels import N_PARAMS, advance_period
from controller.sim.patient import Patient, StepImpedance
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
    tau_actuator_nm: NDArray[np.float64]  # what the actuators delivered (no passive springs)
    robot_stiffness_nm_per_rad: NDArray[np.float64]
    patient_stiffness_nm_per_rad: NDArray[np.float64]  # (steps, 3, 2) drawn per step
    patient_damping_nms_per_rad: NDArray[np.float64]  # (steps, 3, 2)
    saturated_ticks: int
    wall_time_s: float

    @property
    def steps(self) -> int:
        return self.q_rad.shape[0]

    @property
    def tau_robot_measured_nm(self) -> NDArray[np.float64]:
        """(steps, ticks, 3): the joint torque as the exoskeleton knows it (see
        :func:`measured_joint_torque`); what estimators may use."""
        return measured_joint_torque(
            self.setup.exoskeleton,
            self.tau_actuator_nm,
            self.q_measured_rad,
            self.qd_measured_rad_s,
        )

    @property
    def simulated_time_s(self) -> float:
        """Walking time the run stands for (whole strides, stance included)."""
        return self.steps * self.setup.gait.stride_time_s


ProgressCallback = Callable[[int, int], None]


def measured_joint_torque(
    exoskeleton: Exoskeleton,
    tau_actuator_nm: NDArray[np.float64],
    q_measured_rad: NDArray[np.float64],
    qd_measured_rad_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The joint torque the exoskeleton can know (arrays ``(..., 3)``): what its actuators
    delivered, plus its passive springs evaluated at the *measured* angles (a real device has
    no other)."""
    return tau_actuator_nm + exoskeleton.passive_torque(q_measured_rad, qd_measured_rad_s)


@dataclass(frozen=True, slots=True)
class TickTruth:
    """What really happened at one tick (the simulator's hidden truth), model convention."""

    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    tau_command_nm: NDArray[np.float64]  # after masking and clipping
    tau_robot_nm: NDArray[np.float64]  # at the joint: actuator output + passive springs
    tau_actuator_nm: NDArray[np.float64]  # the actuator output alone
    tau_user_nm: NDArray[np.float64]
    saturated: bool


class SimulatedLeg:
    """The physical world, one control tick at a time: leg, patient, actuator and sensors.

    Used by :class:`Simulator` (which adds a controller and a log) and by the plant interface
    of the real-time loop. Per step::

        leg.start_step(i)
        while not leg.step_done:
            state = leg.measure()                 # what a controller may see
            truth = leg.apply(torque_command)     # hold the torque for one tick
    """

    def __init__(self, setup: SimulationSetup, *, compiled: bool = True) -> None:
        """``compiled``: advance a period with :func:`controller.sim.kernels.advance_period`
        (the ``rk4`` integrator); False runs the same arithmetic in Python (the reference)."""
        self.setup = setup
        exo = setup.exoskeleton
        self.model = LegModel(leg_parameters(setup.subject, exo.links, exo.worn_segments))
        self._active = exo.active_mask
        self.actuator: Actuator = (
            SeriesElasticActuator(self._active, setup.sea)
            if setup.actuator == "rsea"
            else IdealTorqueSource()
        )
        seeds = np.random.SeedSequence(setup.seed).spawn(2)
        self._patient_rng = np.random.default_rng(seeds[0])
        self._noise_rng = np.random.default_rng(seeds[1])
        self._noise_rad = math.radians(setup.sensors.angle_noise_std_deg)
        self._velocity = VelocityFilter(setup.sensors.velocity_cutoff_hz, setup.dt_s)
        self._advance = self._advance_scipy if setup.integrator == "scipy" else self._advance_rk4
        self.compiled = compiled and setup.integrator == "rk4"
        self._build_reference_grid()
        self._build_kernel_parameters()
        self.step_index = -1
        self.tick = self.ticks_per_step  # no step started yet
        self.impedance: StepImpedance | None = None
        self._x = np.zeros(6 + self.actuator.n_states)
        self._tau_cmd = np.zeros(3)

    # -- the reference, sampled once at every RK4 stage time of a swing phase ---------------

    def _build_reference_grid(self) -> None:
        s = self.setup
        n = s.ticks_per_step
        self._h = s.dt_s / s.substeps
        halves = 2 * s.substeps * n + 1  # stage times are multiples of h/2
        t_grid = np.arange(halves, dtype=np.float64) * (0.5 * self._h)
        phase = s.gait.toe_off_phase + t_grid / s.gait.stride_time_s
        q_d, qd_d, qdd_d = s.gait.sample_many(np.minimum(phase, 1.0 - 1e-12))
        self._grid_q = np.ascontiguousarray(q_d, dtype=np.float64)
        self._grid_sub = np.where(phase < s.gait.subphase_split_phase, 1, 2).astype(np.int8)
        tick = np.arange(n) * 2 * s.substeps
        self.tick_phase = phase[tick]
        self.tick_subphase = self._grid_sub[tick]
        self.references = [
            ReferenceSample(float(phase[i]), int(self._grid_sub[i]), q_d[i], qd_d[i], qdd_d[i])
            for i in tick
        ]

    def _build_kernel_parameters(self) -> None:
        """The arrays :func:`~controller.sim.kernels.advance_period` reads, built once."""
        exo = self.setup.exoskeleton
        p = np.zeros(N_PARAMS)
        p[0] = exo.passive.stiffness_nm_per_rad
        p[1] = exo.passive.damping_nms_per_rad
        if isinstance(self.actuator, SeriesElasticActuator):
            sea = self.actuator.params
            p[2:8] = (
                sea.spring_nm_per_rad,
                sea.motor_inertia_kg_m2,
                sea.motor_friction_nms_per_rad,
                sea.torque_gain,
                sea.torque_damping,
                sea.motor_torque_limit_nm,
            )
        self._kernel_p = p
        self._passive_mask = np.ascontiguousarray(exo.passive_mask)
        self._rest = np.ascontiguousarray(OFFSET_RAD, dtype=np.float64)
        self._torques = np.zeros((3, 3))

    @property
    def ticks_per_step(self) -> int:
        return self.setup.ticks_per_step

    @property
    def dt_s(self) -> float:
        return self.setup.dt_s

    @property
    def step_done(self) -> bool:
        return self.tick >= self.ticks_per_step

    @property
    def reference(self) -> ReferenceSample:
        """The desired state at the current tick."""
        return self.references[self.tick]

    @property
    def t_s(self) -> float:
        """Session time of the current tick (stance phases included)."""
        g = self.setup.gait
        return (self.step_index + g.toe_off_phase) * g.stride_time_s + self.tick * self.dt_s

    # -- ticking -----------------------------------------------------------------------------

    def start_step(self, index: int) -> StepImpedance:
        """Toe-off of step ``index``: draw the patient's impedance, put the leg on the reference."""
        patient = self.setup.patient.at_step(index)  # a scheduled change takes effect here
        self.impedance = patient.draw(self._patient_rng, self._active)
        first = self.references[0]
        self._x = np.concatenate(
            [first.q_rad, first.qd_rad_s, self.actuator.initial_state(first.q_rad, first.qd_rad_s)]
        )
        self._velocity.reset(first.q_rad, first.qd_rad_s)
        self._tau_cmd = np.zeros(3)
        self.step_index = index
        self.tick = 0
        return self.impedance

    def measure(self) -> JointState:
        """Encoder angles with noise and the filtered velocity, at the current tick."""
        q = self._x[:3]
        if self._noise_rad > 0.0:
            q_meas = q + self._noise_rng.normal(0.0, self._noise_rad, 3)
        else:
            q_meas = q.copy()
        if self.tick == 0:
            qd_meas = self.references[0].qd_rad_s.copy()  # the filter ran through stance
            self._velocity.reset(q_meas, qd_meas)
        else:
            qd_meas = self._velocity.update(q_meas)
        return JointState(self.t_s, q_meas, qd_meas)

    def apply(self, command_nm: NDArray[np.float64]) -> TickTruth:
        """Hold ``command_nm`` (model convention) for one tick and advance the world.

        The command is masked to the active joints and clipped to the torque limit.

        Raises:
            ControllerOutputError: a command that is not three finite numbers (the run stops).
            RuntimeError: no step in progress.
        """
        if self.step_done or self.impedance is None:
            raise RuntimeError("SimulatedLeg.apply: call start_step() first")
        command = np.asarray(command_nm, dtype=float)
        if command.shape != (3,) or not np.isfinite(command).all():
            raise ControllerOutputError(
                f"torque command {command!r} at step {self.step_index}, tick {self.tick}: a "
                "finite torque per joint is required; joint stopped"
            )
        limit = self.setup.torque_limit_nm
        command = np.where(self._active, command, 0.0)
        clipped = np.minimum(np.maximum(command, -limit), limit)  # np.clip, at a third the cost
        self._tau_cmd = clipped
        if self.compiled:
            return self._apply_compiled(command, clipped)
        x = self._x
        q, qd = x[:3].copy(), x[3:6].copy()
        _, tau_act = self.actuator.derivative(x[6:], q, qd, clipped)
        ref = self.references[self.tick]
        truth = TickTruth(
            q_rad=q,
            qd_rad_s=qd,
            tau_command_nm=clipped,
            tau_robot_nm=tau_act + self.setup.exoskeleton.passive_torque(q, qd),
            tau_actuator_nm=tau_act,
            tau_user_nm=self.impedance.torque(ref.subphase, q, qd, ref.q_rad),
            saturated=bool(np.any(clipped != command)),
        )
        self._x = self._advance(self._derivative, self.tick * self.dt_s, x)
        self.tick += 1
        return truth

    def _apply_compiled(
        self, command: NDArray[np.float64], clipped: NDArray[np.float64]
    ) -> TickTruth:
        """:meth:`apply`'s period in one call of the compiled kernel (same arithmetic)."""
        assert self.impedance is not None
        x = self._x
        x_next = np.empty_like(x)
        torques = self._torques
        advance_period(
            self.model.constants,
            self._kernel_p,
            self._passive_mask,
            self._rest,
            self._active,
            self.actuator.n_states,
            np.ascontiguousarray(self.impedance.stiffness_nm_per_rad, dtype=np.float64),
            np.ascontiguousarray(self.impedance.damping_nms_per_rad, dtype=np.float64),
            self._grid_q,
            self._grid_sub,
            self.tick,
            self.setup.substeps,
            self._h,
            clipped,
            x,
            x_next,
            torques,
        )
        truth = TickTruth(
            q_rad=x[:3].copy(),
            qd_rad_s=x[3:6].copy(),
            tau_command_nm=clipped,
            tau_robot_nm=torques[0] + torques[1],
            tau_actuator_nm=torques[0].copy(),
            tau_user_nm=torques[2].copy(),
            saturated=bool((clipped != command).any()),
        )
        self._x = x_next
        self.tick += 1
        return truth

    # -- the continuous dynamics between ticks ------------------------------------------------

    def _reference_q(self, t: float) -> tuple[NDArray[np.float64], int]:
        """The patient's target ``t`` s into swing: tabulated at RK4 stage times."""
        pos = t / (0.5 * self._h)
        i = round(pos)
        if abs(pos - i) < 1e-6:
            return self._grid_q[i], int(self._grid_sub[i])
        gait = self.setup.gait
        phase = gait.toe_off_phase + t / gait.stride_time_s
        return gait.sample(phase).q_rad, 1 if phase < gait.subphase_split_phase else 2

    def _derivative(self, t: float, xs: NDArray[np.float64]) -> NDArray[np.float64]:
        q, qd = xs[:3], xs[3:6]
        q_target, subphase = self._reference_q(t)
        assert self.impedance is not None
        tau_user = self.impedance.torque(subphase, q, qd, q_target)
        d_act, tau_act = self.actuator.derivative(xs[6:], q, qd, self._tau_cmd)
        tau = tau_act + self.setup.exoskeleton.passive_torque(q, qd) + tau_user
        return np.concatenate([qd, self.model.forward_dynamics(q, qd, tau), d_act])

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
        sol = solve_ivp(f, (t0, t0 + self.dt_s), x, method="RK45", rtol=1e-8, atol=1e-10)
        if not sol.success:
            raise ExotutorError(f"solve_ivp failed at t = {t0:.4f} s: {sol.message}")
        return sol.y[:, -1]


_LOGGED = (
    "q", "qd", "q_meas", "qd_meas", "tau_user", "tau_robot", "tau_act", "tau_cmd", "k_robot",
)  # fmt: skip


class Simulator:
    """Runs one controller against one simulated patient for a number of steps."""

    def __init__(self, setup: SimulationSetup, controller: Controller) -> None:
        self.setup = setup
        self.controller = controller
        self.leg = SimulatedLeg(setup)
        controller.attach(ControlContext(self.leg.model, setup.gait, setup.exoskeleton, setup.dt_s))

    def run(self, steps: int, progress: ProgressCallback | None = None) -> SimulationResult:
        """Simulate ``steps`` swing phases; ``progress(done, total)`` is called after each.

        Raises:
            ConfigError: ``steps`` outside 1-100000.
            ControllerOutputError: the controller returned a non-finite torque.
        """
        if not (1 <= steps <= 100_000):
            raise ConfigError(f"steps = {steps}: allowed range is 1-100000")
        s, leg = self.setup, self.leg
        n = leg.ticks_per_step
        log = {name: np.zeros((steps, n, 3)) for name in _LOGGED}
        k_patient = np.zeros((steps, 3, 2))
        b_patient = np.zeros((steps, 3, 2))
        t_s = np.zeros((steps, n))
        saturated = 0
        started = time.perf_counter()
        self.controller.reset()
        for step in range(steps):
            impedance = leg.start_step(step)
            k_patient[step] = impedance.stiffness_nm_per_rad
            b_patient[step] = impedance.damping_nms_per_rad
            rows = {k: v[step] for k, v in log.items()}
            self.controller.begin_step(step)
            for k in range(n):
                state = leg.measure()
                command = self.controller.step(state, leg.reference, s.dt_s)
                try:
                    truth = leg.apply(command)
                except ControllerOutputError as err:
                    raise ControllerOutputError(
                        f"controller {self.controller.kind!r}: {err}"
                    ) from err
                saturated += truth.saturated
                t_s[step, k] = state.t_s
                rows["q"][k] = truth.q_rad
                rows["qd"][k] = truth.qd_rad_s
                rows["q_meas"][k] = state.q_rad
                rows["qd_meas"][k] = state.qd_rad_s
                rows["tau_cmd"][k] = truth.tau_command_nm
                rows["tau_robot"][k] = truth.tau_robot_nm
                rows["tau_act"][k] = truth.tau_actuator_nm
                rows["tau_user"][k] = truth.tau_user_nm
                rows["k_robot"][k] = np.where(
                    s.exoskeleton.active_mask, self.controller.stiffness_nm_per_rad, 0.0
                )
            self.controller.end_step(self._step_record(step, t_s[step], rows))
            if progress is not None:
                progress(step + 1, steps)
        q_ref = np.array([r.q_rad for r in leg.references])
        qd_ref = np.array([r.qd_rad_s for r in leg.references])
        return SimulationResult(
            setup=s,
            controller_kind=self.controller.kind,
            t_s=t_s,
            phase=leg.tick_phase.copy(),
            subphase=leg.tick_subphase.copy(),
            q_rad=log["q"],
            qd_rad_s=log["qd"],
            q_measured_rad=log["q_meas"],
            qd_measured_rad_s=log["qd_meas"],
            q_desired_rad=q_ref,
            qd_desired_rad_s=qd_ref,
            tau_user_nm=log["tau_user"],
            tau_robot_nm=log["tau_robot"],
            tau_command_nm=log["tau_cmd"],
            tau_actuator_nm=log["tau_act"],
            robot_stiffness_nm_per_rad=log["k_robot"],
            patient_stiffness_nm_per_rad=k_patient,
            patient_damping_nms_per_rad=b_patient,
            saturated_ticks=saturated,
            wall_time_s=time.perf_counter() - started,
        )

    def _step_record(
        self, step: int, t_s: NDArray[np.float64], rows: dict[str, NDArray]
    ) -> StepRecord:
        leg = self.leg
        return StepRecord(
            index=step,
            t_s=t_s.copy(),
            phase=leg.tick_phase.copy(),
            subphase=leg.tick_subphase.copy(),
            q_rad=rows["q_meas"].copy(),
            qd_rad_s=rows["qd_meas"].copy(),
            q_desired_rad=np.array([r.q_rad for r in leg.references]),
            tau_robot_nm=measured_joint_torque(
                self.setup.exoskeleton, rows["tau_act"], rows["q_meas"], rows["qd_meas"]
            ),
        )
