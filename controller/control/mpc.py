"""Stiffness MPC (seed 002 chapter 6): at every tick, the robot stiffness that best trades the
patient's tracking error against the robot's own torque over the next 50 ms.

Each tick:

1. the patient's torque is estimated from the measured signals (an estimator of
   :mod:`controller.estimation`, fed the torque the robot applied);
2. the leg is predicted ``horizon`` ticks ahead with the model (eq. 6.1) and the robot's
   impedance law (6.2), along the reference, with the patient's torque predicted as below;
3. ``J(K) = sum_j alpha (q_d - q)^2 + beta * effort`` over the actuated joints (6.3, 6.6) is
   lowered by projected descent in ``[0, K_max]`` (6.4, with Newton's step: the curvature
   comes with the gradient's own finite differences), warm-started from the last tick's
   stiffness;
4. the new stiffness is rate-limited (it never jumps) and the impedance law is applied.

Two formulations (``cost``):

* ``"seed"``: seed 002 eqs. 6.3/6.6 literally: the effort is the whole robot torque
  ``(K q~ - B q')^2`` and the patient's torque estimate is held over the horizon. With
  damping (the product's default 2 N m s/rad) the effort is lowest where the spring torque
  cancels the damper's, ``K = B q' / q~``: the better the patient tracks, the stiffer that is,
  so an active patient got *more* stiffness than a passive one (141 vs 37 N m/rad). Kept for
  the seed's Table 10 (damping 0 there).
* ``"assist"`` (the default): the effort is the robot's *assistive* torque, its spring
  ``K q~``, plus the stiffness priced at an error tolerance (``error_tolerance_deg``):
  ``beta K^2 (q~^2 + tol^2)`` (:data:`controller.control.rollout.EFFORT_ASSIST`). The damper
  acts in the prediction but is not charged (the therapist sets it; the optimiser cannot
  trade it away). And the patient is predicted by the impedance estimated from the finished
  steps (seed 002 eqs. 4.30-4.31, per joint and sub-phase), anchored at the current torque
  estimate: a patient whose own stiffness pulls the leg back is seen to do so, so the robot
  leaves the correction to them. Together: the effort rises with ``K`` at any damping, a
  larger error earns a stiffer robot, and a patient who contributes less (passive, more
  impaired, tired) is given more.

The weights and limits can be changed between ticks (:meth:`StiffnessMPC.set_parameters`):
the whole change is validated first and refused as a whole, so the old values stay in force.
Every tick leaves an :class:`MpcExplanation` so a dashboard can say *why* stiffness moved:
which cost term pushed it, and which way.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.control.base import (
    STIFFNESS_CEILING_NM_PER_RAD,
    BaseController,
    ControlContext,
    passive_impedance,
    per_joint,
)
from controller.control.horizon import (
    applied_torque,
    gait_series,
    horizon_reference,
    patient_model,
)
from controller.control.rollout import (
    EFFORT_ASSIST,
    EFFORT_TOTAL,
    H_USER_B,
    H_USER_K,
    J_Q_DESIRED,
    J_QD_DESIRED,
    J_STIFFNESS0,
    J_USER_TAU,
    N_OUT,
    OUT_CHANGE,
    OUT_EFFORT_GRADIENT,
    OUT_RATE_LIMITED,
    OUT_STIFFNESS,
    OUT_TORQUE,
    OUT_TRACKING_GRADIENT,
    S_DT,
    S_MAX_CHANGE,
    RolloutProblem,
    mpc_solve,
    rollout_problem,
)
from controller.errors import ConfigError
from controller.model.conventions import OFFSET_RAD
from controller.model.gait import ReferenceSample
from controller.model.impedance import SEED_DAMPING_ON, check_damping_on
from controller.types import JointState, StepRecord
from controller.validation import check_ranges

Vector = NDArray[np.float64]

COSTS = ("assist", "seed")
"""``assist``: the product's assist-as-needed cost (default); ``seed``: eq. 6.3 literally."""
FINITE_DIFFERENCE_NM_PER_RAD = 0.01
"""The step of the solve's finite differences (gradient and curvature of J in the stiffness)."""
DEFAULT_HORIZON = {"assist": 20, "seed": 10}
"""Prediction ticks :class:`StiffnessMPC` uses when none is given. The seed's N = 10 (50 ms, seed 002 §6.1); the
``assist`` cost looks 100 ms ahead, long enough for the patient's own stiffness (about
20 rad/s with the leg's inertia) to act in the prediction, which is what tells an active
patient from a passive one."""


@dataclass(frozen=True, slots=True)
class MpcParameters:
    """The tunable parameters of the stiffness MPC, validated as a whole.

    ``alpha`` weighs the squared tracking error (1/rad^2) and ``beta`` the squared robot torque
    (1/(N m)^2), per joint or one value for all; only their ratio shapes the optimum.
    ``cost`` chooses the formulation (module docstring); ``error_tolerance_deg`` is the
    tolerance of the ``assist`` cost and ``patient_update_weight`` the weight of the newest
    step in its running estimate of the patient's impedance (1: the last step alone).
    ``damping_on`` is where the robot's damper acts (:mod:`controller.model.impedance`): on the
    error to the reference's velocity (default) or, the seed's law, on the joint's velocity.

    Raises:
        ConfigError: a negative, non-finite or out-of-range value (the message names it).
    """

    alpha: float = 1.5e4
    beta: float = 1.0
    stiffness_max_nm_per_rad: float = STIFFNESS_CEILING_NM_PER_RAD
    damping_nms_per_rad: float = 2.0
    horizon: int = 20
    learning_rate: float = 2.0
    iterations: int = 10
    stiffness_rate_limit_nm_per_rad_s: float = 200.0
    substeps: int = 2
    cost: str = "assist"
    error_tolerance_deg: float = 5.0
    patient_update_weight: float = 0.5
    damping_on: str = "velocity_error"

    def __post_init__(self) -> None:
        if self.cost not in COSTS:
            raise ConfigError(
                f"controller.cost = {self.cost!r}: allowed values are {', '.join(COSTS)}"
            )
        check_damping_on(self.damping_on)
        check_ranges(
            "controller",
            self,
            {
                "alpha": (0.0, 1e9),
                "beta": (0.0, 1e9),
                "stiffness_max_nm_per_rad": (1e-9, 500.0),
                "damping_nms_per_rad": (0.0, 50.0),
                "horizon": (1, 200),
                "learning_rate": (1e-9, 1e6),
                "iterations": (1, 100),
                "stiffness_rate_limit_nm_per_rad_s": (1e-9, 1e6),
                "substeps": (1, 20),
                "error_tolerance_deg": (0.0, 45.0),
                "patient_update_weight": (0.01, 1.0),
            },
        )
        for name in ("horizon", "iterations", "substeps"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ConfigError(
                    f"controller.{name} = {getattr(self, name)!r}: must be an integer"
                )
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.alpha == 0.0 and self.beta == 0.0:
            raise ConfigError("controller.alpha and controller.beta: at least one must be > 0")


_DEFAULTS = MpcParameters()


@dataclass(frozen=True, slots=True)
class MpcExplanation:
    """Why the stiffness is what it is, for the tick just computed."""

    tracking_cost: float  # alpha-weighted squared error over the horizon
    effort_cost: float  # beta-weighted squared robot torque over the horizon
    stiffness_nm_per_rad: Vector  # (3,) after the rate limit
    stiffness_change_sign: NDArray[np.int8]  # (3,) -1 softer, 0 held, +1 stiffer
    rate_limited: NDArray[np.bool_]  # (3,) the optimum moved faster than the rate limit
    patient_torque_estimate_nm: Vector  # (3,)
    tracking_gradient: Vector = field(default_factory=lambda: np.zeros(3))
    """(3,) d(tracking part)/dK at the stiffness in force before this tick: < 0 asks stiffer."""
    effort_gradient: Vector = field(default_factory=lambda: np.zeros(3))
    """(3,) d(effort part)/dK there: > 0 asks softer (under ``seed`` with damping it can be
    < 0: the effort asking for a stiffer robot, the inversion)."""
    cost: str = "assist"

    @property
    def driver(self) -> tuple[str, ...]:
        """Per joint, the cost term that pushed the stiffness the way it moved: ``tracking``
        or ``effort``; ``none`` where it held (a joint the robot does not drive, or no move)."""
        out = []
        for sign, g_t, g_e in zip(
            self.stiffness_change_sign, self.tracking_gradient, self.effort_gradient, strict=True
        ):
            if sign == 0:
                out.append("none")
            else:  # each term pushes along -gradient; the larger push the way it moved wins
                out.append("tracking" if -sign * g_t >= -sign * g_e else "effort")
        return tuple(out)

    def describe(self, joint: int) -> str:
        """One sentence for a dashboard: which term moved joint ``joint``'s stiffness, and how."""
        sign = int(self.stiffness_change_sign[joint])
        if sign == 0:
            return "stiffness held"
        way = "stiffer" if sign > 0 else "softer"
        why = {
            ("tracking", 1): "to cut the predicted tracking error",
            ("tracking", -1): "a stiffer robot would overshoot the reference",
            ("effort", -1): "to save robot torque the patient does not need",
            ("effort", 1): "the effort term rewards cancelling the damper (seed cost)",
        }[(self.driver[joint], sign)]
        return f"{way}: {why}"


class StiffnessMPC(BaseController):
    """Assist-as-needed stiffness by model-predictive control (``kind = "mpc"``).

    Args:
        alpha, beta, stiffness_max_nm_per_rad, damping_nms_per_rad, horizon, learning_rate,
            iterations, stiffness_rate_limit_nm_per_rad_s, cost, error_tolerance_deg,
            patient_update_weight, damping_on: see :class:`MpcParameters`.
        stiffness_nm_per_rad: the stiffness at the start of the session (N m/rad).
        estimator: patient-torque estimator kind (``observer``, ``kalman``, ``augmented``).
    """

    kind = "mpc"

    def __init__(
        self,
        alpha: float = _DEFAULTS.alpha,
        beta: float = _DEFAULTS.beta,
        stiffness_nm_per_rad: float | ArrayLike = 30.0,
        stiffness_max_nm_per_rad: float = _DEFAULTS.stiffness_max_nm_per_rad,
        damping_nms_per_rad: float = _DEFAULTS.damping_nms_per_rad,
        horizon: int | None = None,
        learning_rate: float = _DEFAULTS.learning_rate,
        iterations: int = _DEFAULTS.iterations,
        stiffness_rate_limit_nm_per_rad_s: float = _DEFAULTS.stiffness_rate_limit_nm_per_rad_s,
        estimator: str = "observer",
        cost: str = _DEFAULTS.cost,
        error_tolerance_deg: float = _DEFAULTS.error_tolerance_deg,
        patient_update_weight: float = _DEFAULTS.patient_update_weight,
        damping_on: str = _DEFAULTS.damping_on,
    ) -> None:
        self.params = MpcParameters(
            alpha=alpha,
            beta=beta,
            stiffness_max_nm_per_rad=stiffness_max_nm_per_rad,
            damping_nms_per_rad=damping_nms_per_rad,
            horizon=DEFAULT_HORIZON.get(cost, 20) if horizon is None else horizon,
            learning_rate=learning_rate,
            iterations=iterations,
            stiffness_rate_limit_nm_per_rad_s=stiffness_rate_limit_nm_per_rad_s,
            cost=cost,
            error_tolerance_deg=error_tolerance_deg,
            patient_update_weight=patient_update_weight,
            damping_on=damping_on,
        )
        initial = per_joint(
            stiffness_nm_per_rad,
            "stiffness_nm_per_rad",
            self.params.stiffness_max_nm_per_rad,
            "stiffness_max_nm_per_rad",
        )
        self._initial = initial
        self._stiffness = initial.copy()
        self.estimator_kind = estimator
        self._estimator: Any = None
        self._last_tau = np.zeros(3)
        self._active = np.ones(3, dtype=bool)  # until attached
        self._needs_estimator_reset = True
        self.explanation: MpcExplanation | None = None
        self._patient_k: Vector | None = None  # (3, 2) running estimate, None until a step ends
        self._patient_b: Vector | None = None
        self._tracker: Any = None
        self._tracking_step = False
        self._solution = np.zeros((N_OUT, 3))  # mpc_solve's output, reused every tick
        self._applied = np.zeros(3)

    # -- set-up ------------------------------------------------------------------------------

    def attach(self, context: ControlContext) -> None:
        super().attach(context)
        exo = context.exoskeleton
        self._active = exo.active_mask
        self._passive_k, self._passive_b = passive_impedance(exo)
        from controller.estimation.impedance_ls import ImpedanceTracker
        from controller.estimation.registry import make_estimator

        self._estimator = make_estimator(self.estimator_kind, context.model)
        self._tracker = ImpedanceTracker(self._estimator)
        self._tracking_step = False  # the tracker has begun the step in progress
        self._apply_parameters()

    def _apply_parameters(self) -> None:
        """The solve's problem for the parameters in force; the tick writes its inputs into it
        in place, through the views kept here (nothing is allocated per tick)."""
        assert self.context is not None
        p = self.params
        assist = p.cost == "assist"
        self._velocity_error = p.damping_on != SEED_DAMPING_ON
        self._series = gait_series(self.context.gait, velocity=self._velocity_error)
        self._problem = rollout_problem(
            self.context.model.constants,
            p.horizon,
            dt_s=self.context.dt_s,
            substeps=p.substeps,
            effort_mode=EFFORT_ASSIST if assist else EFFORT_TOTAL,
            tolerance_rad=float(np.deg2rad(p.error_tolerance_deg)) if assist else 0.0,
            stiffness_max=p.stiffness_max_nm_per_rad,
            learning_rate=p.learning_rate,
            iterations=p.iterations,
            delta=FINITE_DIFFERENCE_NM_PER_RAD,
            alpha=np.where(self._active, p.alpha, 0.0),
            beta=np.where(self._active, p.beta, 0.0),
            passive_k=self._passive_k,
            passive_b=self._passive_b,
            passive_rest=OFFSET_RAD,
            active=self._active,
            damping=np.where(self._active, p.damping_nms_per_rad, 0.0),
        )
        pr = self._problem
        self._phases = np.zeros(p.horizon + 1)
        self._x0 = pr.x0  # [q, q'] of the tick, C-contiguous whatever the plant sends
        self._q_ref = pr.q_ref
        self._qd_ref = pr.qd_ref  # stays zero under the seed's law
        self._qd_desired = pr.joint[J_QD_DESIRED]
        self._warm = pr.joint[J_STIFFNESS0]
        self._q_desired = pr.joint[J_Q_DESIRED]
        self._held = pr.joint[J_USER_TAU]
        self._user_k = pr.horizon[H_USER_K]
        self._user_b = pr.horizon[H_USER_B]

    @property
    def problem(self) -> RolloutProblem:
        """The problem the last tick solved (its inputs as the tick wrote them; the robot's
        planes as the solve left them): what the tick benchmark solves again."""
        return self._problem

    live_parameters: frozenset[str] = frozenset(MpcParameters.__dataclass_fields__)
    """What :meth:`set_parameters` changes between ticks (the loop rebuilds for the rest)."""

    def set_parameters(self, **changes: Any) -> MpcParameters:
        """Change weights or limits between ticks (the API's live tuning).

        Raises:
            ConfigError: an unknown name or an invalid value; nothing is changed then.
        """
        unknown = sorted(set(changes) - set(MpcParameters.__dataclass_fields__))
        if unknown:
            raise ConfigError(
                f"controller.{unknown[0]}: not a live parameter of the MPC; allowed: "
                f"{', '.join(MpcParameters.__dataclass_fields__)}"
            )
        new = replace(self.params, **changes)  # validates everything before anything changes
        self.params = new
        self._stiffness = np.minimum(self._stiffness, new.stiffness_max_nm_per_rad)
        if self.context is not None:
            self._apply_parameters()
        return new

    def reset(self) -> None:
        self._stiffness = np.minimum(self._initial, self.params.stiffness_max_nm_per_rad)
        self._last_tau = np.zeros(3)
        self.explanation = None
        self._patient_k = None
        self._patient_b = None
        if getattr(self, "_tracker", None) is not None:
            self._tracker.reset()

    @property
    def patient_estimate(self) -> tuple[Vector, Vector] | None:
        """The running estimate of the patient's (stiffness, damping), each (3, 2), that the
        ``assist`` cost predicts with; None before the first step has ended."""
        if self._patient_k is None or self._patient_b is None:
            return None
        return self._patient_k.copy(), self._patient_b.copy()

    def end_step(self, record: StepRecord) -> None:
        """Take the patient's impedance as fitted so far (seed 002 eqs. 4.30-4.31, by the
        recursive least squares the estimator feeds every tick: nothing heavy at heel strike,
        where a real-time loop has one tick) and blend it into the estimate the prediction
        uses for the next step (``patient_update_weight``), so a patient who recovers or tires
        is followed within a few steps."""
        if self.context is None or self.params.cost != "assist" or not self._tracking_step:
            return
        present = self.context.exoskeleton.present_mask[:, None]  # no encoder, no estimate
        k = np.where(present, np.clip(self._tracker.stiffness_nm_per_rad, 0.0, None), 0.0)
        b = np.where(present, np.clip(self._tracker.damping_nms_per_rad, 0.0, None), 0.0)
        if self._patient_k is None or self._patient_b is None:
            self._patient_k, self._patient_b = k, b
        else:
            w = self.params.patient_update_weight
            self._patient_k = (1.0 - w) * self._patient_k + w * k
            self._patient_b = (1.0 - w) * self._patient_b + w * b

    def _patient_model(self, x0: Vector, tau_user_hat: Vector) -> None:
        """The held torque and the patient's K and B along the horizon, for the rollout, into
        ``_held``, ``_user_k``, ``_user_b`` (after ``_phases`` and ``_q_ref`` are written).

        ``seed``, or no step finished yet: the estimate held, as eq. 6.3 (zero impedance:
        arrays all the same, so the kernels compile once, in the loop's warm-up step, and not
        at the first heel strike of a live session). ``assist``: the estimated impedance of
        each tick's sub-phase acts about the reference, and the held part is what it does not
        explain now, so the prediction starts at the estimate."""
        if self.context is None or self._patient_k is None or self._patient_b is None:
            self._held[:] = tau_user_hat
            self._user_k[:] = 0.0
            self._user_b[:] = 0.0
            return
        patient_model(
            self._phases, self.context.gait.subphase_split_phase, self._patient_k,
            self._patient_b, self._q_ref[0], x0, tau_user_hat, self._held, self._user_k,
            self._user_b,
        )  # fmt: skip

    def begin_step(self, index: int) -> None:
        """Each swing starts from toe-off with the estimator re-initialised (stance is not
        simulated, so its history ends here)."""
        self._needs_estimator_reset = True

    @property
    def stiffness_nm_per_rad(self) -> Vector:
        return (
            np.where(self._active, self._stiffness, 0.0) if self.context else self._stiffness.copy()
        )

    @property
    def damping_nms_per_rad(self) -> Vector:
        """The robot damping in force (what :meth:`step`'s impedance law applies), per joint:
        the loop records it, so the record says what the robot did (issue 16 point 9)."""
        return np.where(self._active, self.params.damping_nms_per_rad, 0.0)

    # -- the tick ----------------------------------------------------------------------------

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        if self.context is None:
            raise RuntimeError("StiffnessMPC.step: attach() the controller to a system first")
        ctx, p = self.context, self.params
        q, qd = state.q_rad, state.qd_rad_s
        if self._needs_estimator_reset:
            self._tracking_step = p.cost == "assist"
            if self._tracking_step:  # resets the estimator too
                self._tracker.begin_step(q, qd, reference.q_rad, reference.subphase)
            else:
                self._estimator.reset(q, qd)
            self._last_tau = np.zeros(3)
            self._needs_estimator_reset = False
        x0 = self._x0
        x0[:3] = q
        x0[3:] = qd
        applied = self._applied
        applied_torque(self._last_tau, self._passive_k, self._passive_b, OFFSET_RAD, x0, applied)
        if self._tracking_step:
            estimate = self._tracker.update(
                q, qd, applied, reference.q_rad, reference.subphase, dt_s
            )
        else:
            estimate = self._estimator.update(q, qd, applied, dt_s)
        tau_user_hat = np.asarray(estimate, dtype=float)
        horizon_reference(
            reference.phase, dt_s / ctx.gait.stride_time_s, *self._series, self._phases,
            self._q_ref, self._qd_ref,
        )  # fmt: skip
        self._patient_model(x0, tau_user_hat)
        self._q_desired[:] = reference.q_rad
        if self._velocity_error:
            self._qd_desired[:] = reference.qd_rad_s
        self._warm[:] = self._stiffness
        scalar = self._problem.scalar
        scalar[S_DT] = dt_s
        scalar[S_MAX_CHANGE] = p.stiffness_rate_limit_nm_per_rad_s * dt_s
        out = self._solution
        _cost, track, effort = mpc_solve(self._problem, out)
        self._stiffness = out[OUT_STIFFNESS].copy()
        tau = out[OUT_TORQUE].copy()
        change = out[OUT_CHANGE]
        self._last_tau = tau
        self.explanation = MpcExplanation(
            tracking_cost=float(track),
            effort_cost=float(effort),
            stiffness_nm_per_rad=self._stiffness.copy(),
            stiffness_change_sign=np.sign(np.round(change, 9)).astype(np.int8),
            rate_limited=out[OUT_RATE_LIMITED] > 0.0,
            patient_torque_estimate_nm=tau_user_hat,
            tracking_gradient=out[OUT_TRACKING_GRADIENT].copy(),
            effort_gradient=out[OUT_EFFORT_GRADIENT].copy(),
            cost=p.cost,
        )
        return tau
