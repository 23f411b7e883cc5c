"""The physical world one control tick at a time: leg, patient, actuator and sensors.

Between two ticks the robot's torque is held (zero-order hold, as a drive does) while the leg,
the patient's muscles and the passive joints evolve continuously under RK4 with ``substeps``
sub-steps per tick:

    H(q) q'' + C(q, q') q' + G(q) = tau_robot + tau_passive + tau_user          (6.7)

* ``tau_user``: the patient's impedance, drawn for this step (:mod:`controller.system.patient`);
* ``tau_passive``: springs and dampers of the exoskeleton's passive joints;
* ``tau_robot``: the controller's command, masked to the active joints, clipped to the torque
  limit, delivered by an ideal torque source or by the rSEA model
  (:mod:`controller.system.actuator`).

With ``schedule = "gait"`` a stance phase follows each swing (:meth:`SimulatedLeg.start_stance`):
the leg follows the reference's stance kinematics, the deviation it had at heel strike fading
with the patient's impedance (``docs/model.md``, *Stance*); the next swing starts from the
reference at toe-off, as every swing of the seed's simulation does.

A controller sees only measured signals: angles with seeded Gaussian encoder noise and a
causally filtered velocity (:class:`controller.system.filters.VelocityFilter`). The reference is
the same every step, so it is sampled once on the grid of RK4 stage times and reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from controller.errors import ExotutorError
from controller.model.conventions import OFFSET_RAD
from controller.model.gait import ReferenceSample
from controller.model.integrators import Derivative, rk4_step
from controller.system.actuator import Actuator, IdealTorqueSource, SeriesElasticActuator
from controller.system.filters import VelocityFilter
from controller.system.kernels import N_PARAMS, advance_period
from controller.system.patient import StepImpedance
from controller.system.setup import SimulationSetup
from controller.types import JointState

STANCE_LOADING_RATE_PER_S = 10.0
"""How fast, 1/s, weight acceptance brings the loaded leg onto the stance pattern whatever the
patient's own impedance (time constant 0.1 s, the loading response's 10 % of a 1 s cycle):
also a passive joint (K = 0) is on the pattern by toe-off. Our modelling choice."""


class ControllerOutputError(ExotutorError, ArithmeticError):
    """A controller produced a non-finite torque: the joint is stopped, the run aborted."""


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

    Used by :class:`~controller.sim.simulator.Simulator` (which adds a controller and a log)
    and by the simulated plant of the real-time loop. Per step::

        leg.start_step(i)
        while not leg.step_done:
            state = leg.measure()                 # what a controller may see
            truth = leg.apply(torque_command)     # hold the torque for one tick
    """

    def __init__(self, setup: SimulationSetup, *, compiled: bool = True) -> None:
        """``compiled``: advance a period with :func:`controller.system.kernels.advance_period`
        (the ``rk4`` integrator); False runs the same arithmetic in Python (the reference)."""
        self.setup = setup
        exo = setup.exoskeleton
        self.model = setup.leg_model()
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
        self.stance_references = setup.stance_references()
        self._stance_tick: int | None = None  # None: in swing (or no step yet)
        self._stance_e = np.zeros(3)
        self._stance_rate = np.zeros(3)
        self.step_index = -1
        self.tick = self.ticks_per_step  # no step started yet
        self.impedance: StepImpedance | None = None
        self._x = np.zeros(6 + self.actuator.n_states)
        self._tau_cmd = np.zeros(3)

    # -- the reference, sampled once at every RK4 stage time of a swing phase ---------------

    def _build_reference_grid(self) -> None:
        grid = self.setup.reference_grid()
        self._h = grid.h_s
        self._grid_q = grid.q_rad
        self._grid_sub = grid.subphase
        self.tick_phase = grid.tick_phase
        self.tick_subphase = grid.tick_subphase
        self.references = grid.references

    def _build_kernel_parameters(self) -> None:
        """The arrays :func:`~controller.system.kernels.advance_period` reads, built once."""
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
    def in_stance(self) -> bool:
        """Between :meth:`start_stance` and the next :meth:`start_step`."""
        return self._stance_tick is not None

    @property
    def step_done(self) -> bool:
        """The swing (or, in stance, the stance) has run all its ticks."""
        if self._stance_tick is not None:
            return self._stance_tick >= len(self.stance_references)
        return self.tick >= self.ticks_per_step

    @property
    def reference(self) -> ReferenceSample:
        """The desired state at the current tick."""
        if self._stance_tick is not None:
            return self.stance_references[self._stance_tick]
        return self.references[self.tick]

    @property
    def t_s(self) -> float:
        """Session time of the current tick (stance phases included)."""
        g = self.setup.gait
        if self._stance_tick is not None:
            return (self.step_index + 1) * g.stride_time_s + self._stance_tick * self.dt_s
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
        self._stance_tick = None
        self.step_index = index
        self.tick = 0
        return self.impedance

    def start_stance(self) -> None:
        """Heel strike of the current step: the stance that follows its swing.

        The stance is kinematic: the foot on the belt and the body's weight close the chain,
        so the leg follows the reference's stance kinematics, and the deviation ``e0`` it
        had at heel strike fades as ``e0 exp(-(K/B + L) t)`` per joint, ``K``, ``B`` the
        patient's impedance of the swing's last sub-phase and ``L``
        :data:`STANCE_LOADING_RATE_PER_S`. The robot's torque does not move a loaded leg
        (the product's stance policy is transparent: zero torque).

        Raises:
            RuntimeError: the swing has not ended.
        """
        if self.impedance is None or self._stance_tick is not None or not self.step_done:
            raise RuntimeError("SimulatedLeg.start_stance: a swing must have just ended")
        k = np.asarray(self.impedance.stiffness_nm_per_rad, dtype=float)[:, 1]
        b = np.asarray(self.impedance.damping_nms_per_rad, dtype=float)[:, 1]
        own = np.divide(k, b, out=np.zeros(3), where=b > 0.0)
        self._stance_rate = np.maximum(own, 0.0) + STANCE_LOADING_RATE_PER_S
        self._stance_e = self._x[:3] - self.stance_references[0].q_rad
        self._stance_tick = 0

    def _apply_stance(
        self, clipped: NDArray[np.float64], command: NDArray[np.float64]
    ) -> TickTruth:
        """One stance tick of :meth:`start_stance`'s kinematics."""
        assert self._stance_tick is not None
        j = self._stance_tick
        q, qd = self._x[:3].copy(), self._x[3:6].copy()
        n = len(self.stance_references)
        nxt = self.stance_references[j + 1] if j + 1 < n else self.references[0]
        decay = np.exp(-self._stance_rate * (j + 1) * self.dt_s)
        e = self._stance_e * decay
        self._x[:3] = nxt.q_rad + e
        self._x[3:6] = nxt.qd_rad_s - self._stance_rate * e
        self._stance_tick = j + 1
        return TickTruth(
            q_rad=q,
            qd_rad_s=qd,
            tau_command_nm=clipped,
            tau_robot_nm=clipped + self.setup.exoskeleton.passive_torque(q, qd),
            tau_actuator_nm=clipped.copy(),
            tau_user_nm=np.zeros(3),  # the stance's joint torques are not modelled
            saturated=bool(np.any(clipped != command)),
        )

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
        stance = self._stance_tick is not None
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
        if stance:
            return self._apply_stance(clipped, command)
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
