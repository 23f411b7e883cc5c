"""Per-step optimal impedance (seed 002 §4.3, §5.2): after each step, the robot stiffness for
the next one.

After every swing phase the patient's impedance is estimated from what was measured during it
(:mod:`controller.estimation`: torque estimator, then least squares per joint and sub-phase),
and SciPy's SLSQP chooses the robot stiffness ``K_r`` (and, optionally, damping ``B_r``) per
actuated joint and sub-phase that minimises the teacher-student cost over a predicted swing

    J = (1/T) int_0^T (q~^T Q q~ + tau_a^T R tau_a) dt                (4.32)

with the model, the reference and the patient impedance estimated so far (a running mean over
the steps, as the seed's Table 7), under ``0 <= K_r <= K_max``. The prediction is the compiled
rollout of :mod:`controller.control.rollout`.

Two effort terms (``cost``), as the MPC's:

* ``"seed"``: ``tau_a = K_r q~ - B_r q'`` whole, eq. 4.32 literally. With damping ``B_r > 0``
  the effort is lowest where the spring cancels the damper, so a patient who tracks well is
  given a *stiffer* robot: at the product's default 2 N m s/rad a mild patient's knee got
  25 / 51 N m/rad and a severe one's 21 / 32 (sub-phase 1 / 2), the order reversed.
* ``"assist"`` (default): the spring torque ``K_r q~`` alone (and, with
  ``optimise_damping``, the damper torque ``B_r q'`` charged on its own, so neither can be
  made cheaper by the other cancelling it). With the patient's impedance in the prediction
  the optimum then follows the patient: in the static limit ``e = d / (K_user + K_r)``,
  ``J ~ (alpha + beta K_r^2) / (K_user + K_r)^2`` is lowest at ``K_r = alpha / (beta K_user)``,
  more for a weaker patient whatever the damping. As the MPC's, the stiffness is also priced
  at an error tolerance, ``beta K_r^2 (q~^2 + tol^2)`` (``error_tolerance_deg``, 5 deg): without
  it both terms scale with the predicted error and the optimum ignores its size (at alpha =
  10^3 every knee got 5-7 N m/rad and a severe patient less torque than a mild one); with it a
  larger error earns a stiffer robot, and alpha = 10^4 brings the active knee to 20-40 N m/rad.

The robot's damper acts on the error to the reference's velocity by default (``damping_on``,
:mod:`controller.model.impedance`), in the applied torque and in the prediction alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from controller.control.base import (
    STIFFNESS_CEILING_NM_PER_RAD,
    BaseController,
    ControlContext,
    passive_impedance,
    per_joint,
)
from controller.control.rollout import (
    EFFORT_ASSIST,
    EFFORT_ASSIST_AND_DAMPER,
    EFFORT_TOTAL,
    rollout_cost,
    rollout_problem,
)
from controller.errors import ConfigError
from controller.model.conventions import OFFSET_RAD
from controller.model.gait import ReferenceSample
from controller.model.impedance import (
    SEED_DAMPING_ON,
    check_damping_on,
    damping_target,
    impedance_torque,
)
from controller.types import JointState, StepRecord
from controller.validation import check_ranges

Vector = NDArray[np.float64]

COSTS = ("assist", "seed")
"""``assist``: the robot's spring (and chosen damper) torque as the effort (default);
``seed``: the whole robot torque, eq. 4.32 literally."""


@dataclass(frozen=True, slots=True)
class OptimalParameters:
    """Weights and bounds of the per-step optimum.

    Raises:
        ConfigError: a negative, non-finite or out-of-range value (the message names it).
    """

    alpha: float = 1.0e4
    beta: float = 1.0
    stiffness_max_nm_per_rad: float = STIFFNESS_CEILING_NM_PER_RAD
    damping_nms_per_rad: float = 2.0
    damping_max_nms_per_rad: float = 10.0
    optimise_damping: bool = False
    substeps: int = 4
    cost: str = "assist"
    damping_on: str = "velocity_error"
    error_tolerance_deg: float = 5.0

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
                "damping_max_nms_per_rad": (0.0, 50.0),
                "substeps": (1, 20),
                "error_tolerance_deg": (0.0, 45.0),
            },
        )
        if self.alpha == 0.0 and self.beta == 0.0:
            raise ConfigError("controller.alpha and controller.beta: at least one must be > 0")


_DEFAULTS = OptimalParameters()

SEED_STUDY_SETTINGS: dict[str, Any] = {
    "alpha": 1.0e3,
    "error_tolerance_deg": 0.0,
    "damping_on": SEED_DAMPING_ON,
}
"""What the reproduction of seed 002 §5.2 (Tables 7-9) runs with: the weights it was
published with before the product's defaults moved (alpha 10^3, no error tolerance) and the
seed's damping law."""


@dataclass(frozen=True, slots=True)
class StepPlan:
    """What :meth:`PerStepOptimal.plan_step` found after one step."""

    patient: tuple[Vector, Vector]
    """The patient's (stiffness, damping), each (3, 2), fitted to that step."""
    stiffness_nm_per_rad: Vector
    damping_nms_per_rad: Vector


class PerStepOptimal(BaseController):
    """Robot impedance per sub-phase, re-optimised after every step (``kind = "optimal"``).

    Args:
        alpha, beta: weights of the squared error (1/rad^2) and robot torque (1/(N m)^2).
        stiffness_nm_per_rad: robot stiffness of the first step, every sub-phase (N m/rad).
        stiffness_max_nm_per_rad: the upper bound ``K_max``.
        damping_nms_per_rad: robot damping (the start value when damping is optimised too).
        optimise_damping: also choose ``B_r`` per joint and sub-phase in ``[0, B_max]``.
        damping_max_nms_per_rad: ``B_max``.
        estimator: patient-torque estimator kind used before the least squares.
        cost: ``assist`` or ``seed`` (module docstring).
        damping_on: where the damper acts, ``velocity_error`` (default) or the seed's
            ``velocity`` (:mod:`controller.model.impedance`); the same in the prediction.
    """

    kind = "optimal"

    def __init__(
        self,
        alpha: float = _DEFAULTS.alpha,
        beta: float = _DEFAULTS.beta,
        stiffness_nm_per_rad: float | ArrayLike = 30.0,
        stiffness_max_nm_per_rad: float = _DEFAULTS.stiffness_max_nm_per_rad,
        damping_nms_per_rad: float = _DEFAULTS.damping_nms_per_rad,
        optimise_damping: bool = _DEFAULTS.optimise_damping,
        damping_max_nms_per_rad: float = _DEFAULTS.damping_max_nms_per_rad,
        estimator: str = "augmented",
        cost: str = _DEFAULTS.cost,
        damping_on: str = _DEFAULTS.damping_on,
        error_tolerance_deg: float = _DEFAULTS.error_tolerance_deg,
    ) -> None:
        self.params = OptimalParameters(
            alpha=alpha,
            beta=beta,
            stiffness_max_nm_per_rad=stiffness_max_nm_per_rad,
            damping_nms_per_rad=damping_nms_per_rad,
            damping_max_nms_per_rad=damping_max_nms_per_rad,
            optimise_damping=bool(optimise_damping),
            cost=cost,
            damping_on=damping_on,
            error_tolerance_deg=error_tolerance_deg,
        )
        initial = per_joint(
            stiffness_nm_per_rad,
            "stiffness_nm_per_rad",
            self.params.stiffness_max_nm_per_rad,
            "stiffness_max_nm_per_rad",
        )
        self._initial = initial
        self.estimator_kind = estimator
        self._active = np.ones(3, dtype=bool)
        self.reset()

    def attach(self, context: ControlContext) -> None:
        super().attach(context)
        exo = context.exoskeleton
        self._active = exo.active_mask
        self._passive_k, self._passive_b = passive_impedance(exo)
        self.reset()

    def reset(self) -> None:
        """Back to the first step's impedance, with nothing learned of the patient."""
        mask = self._active[:, None]
        self._stiffness = np.where(mask, np.repeat(self._initial[:, None], 2, axis=1), 0.0)
        self._damping = np.where(mask, self.params.damping_nms_per_rad, 0.0) * np.ones((3, 2))
        self._estimates: list[tuple[Vector, Vector]] = []
        self._velocity_memo: tuple[StepRecord, Vector] | None = None
        self._column = 0  # the sub-phase column the last tick applied
        self.history: list[Vector] = []  # the robot stiffness (3, 2) used at each step

    @property
    def stiffness_nm_per_rad(self) -> Vector:
        """The stiffness the last tick applied (its sub-phase's; sub-phase 1 before the first
        tick), so what is recorded is what was in force; see :attr:`stiffness_table`."""
        return self._stiffness[:, self._column].copy()

    @property
    def damping_nms_per_rad(self) -> Vector:
        """The robot damping the last tick applied (its sub-phase's), per joint: what the loop
        records (issue 16 point 9)."""
        return self._damping[:, self._column].copy()

    @property
    def stiffness_table(self) -> Vector:
        """Robot stiffness (3 joints, 2 sub-phases) in force for the current step."""
        return self._stiffness.copy()

    @property
    def patient_estimate(self) -> tuple[Vector, Vector] | None:
        """Mean estimated patient (stiffness, damping), each (3, 2), over the steps so far."""
        if not self._estimates:
            return None
        return (
            np.mean([k for k, _ in self._estimates], axis=0),
            np.mean([b for _, b in self._estimates], axis=0),
        )

    def begin_step(self, index: int) -> None:
        self.history.append(self._stiffness.copy())

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        col = self._column = max(reference.subphase, 1) - 1
        tau = impedance_torque(
            self._stiffness[:, col],
            self._damping[:, col],
            reference.q_rad,
            state.q_rad,
            state.qd_rad_s,
            damping_target(self.params.damping_on, reference.qd_rad_s),
        )
        return np.where(self._active, tau, 0.0)

    # -- between steps -----------------------------------------------------------------------

    def end_step(self, record: StepRecord) -> None:
        """Estimate the patient from this step, then optimise the next step's impedance."""
        self.apply_step_plan(self.plan_step(record))

    def plan_step(self, record: StepRecord) -> StepPlan:
        """The heavy half of :meth:`end_step` (11-16 ms): the fit and the optimum. It reads,
        never changes, what :meth:`step` uses, so a real-time loop runs it off the tick
        (:mod:`controller.runtime.step_planner`)."""
        if self.context is None:
            raise RuntimeError("PerStepOptimal.end_step: attach() the controller first")
        estimate = self._estimate_patient(record)
        estimates = [*self._estimates, estimate]
        k_user = np.mean([k for k, _ in estimates], axis=0)
        b_user = np.mean([b for _, b in estimates], axis=0)
        stiffness, damping = self.optimise(record, k_user, b_user)
        return StepPlan(estimate, stiffness, damping)

    def apply_step_plan(self, plan: StepPlan) -> None:
        """The light half of :meth:`end_step`: the plan in force from now."""
        self._estimates.append(plan.patient)
        self._stiffness, self._damping = plan.stiffness_nm_per_rad, plan.damping_nms_per_rad

    def _estimate_patient(self, record: StepRecord) -> tuple[Vector, Vector]:
        """Patient (stiffness, damping), each (3, 2), from one step's measured signals."""
        # imported here: the estimators' least squares import the simulator, which imports us
        from controller.estimation.impedance_ls import estimate_step_impedance

        ctx = self.context
        assert ctx is not None
        est = estimate_step_impedance(
            record, ctx.model, ctx.exoskeleton, estimator=self.estimator_kind
        )
        # A joint without an encoder (absent) has no estimate: predict it without the patient.
        return np.nan_to_num(est.stiffness_nm_per_rad), np.nan_to_num(est.damping_nms_per_rad)

    def predicted_cost(
        self,
        record: StepRecord,
        robot_k: Vector,
        robot_b: Vector,
        user_k: Vector,
        user_b: Vector,
    ) -> tuple[float, float, float]:
        """(J, tracking, effort) of eq. 4.32 over a swing predicted from ``record``'s timing.

        ``robot_k``, ``robot_b``, ``user_k``, ``user_b`` are (3, 2): joint x sub-phase.
        """
        ctx = self.context
        assert ctx is not None
        sub = np.clip(record.subphase.astype(int), 1, 2) - 1
        n = len(sub)
        p = self.params
        if p.cost == "seed":
            mode = EFFORT_TOTAL
        else:
            mode = EFFORT_ASSIST_AND_DAMPER if p.optimise_damping else EFFORT_ASSIST
        qd_ref = 0.0 if p.damping_on == SEED_DAMPING_ON else self._reference_velocity(record)
        problem = rollout_problem(
            ctx.model.constants,
            n,
            dt_s=ctx.dt_s,
            substeps=p.substeps,
            effort_mode=mode,
            tolerance_rad=0.0 if p.cost == "seed" else float(np.deg2rad(p.error_tolerance_deg)),
            alpha=np.where(self._active, p.alpha, 0.0),
            beta=np.where(self._active, p.beta, 0.0),
            passive_k=self._passive_k,
            passive_b=self._passive_b,
            passive_rest=OFFSET_RAD,
            robot_k=robot_k[:, sub].T,
            robot_b=robot_b[:, sub].T,
            user_k=user_k[:, sub].T,
            user_b=user_b[:, sub].T,
            x0=np.concatenate([record.q_desired_rad[0], self._initial_velocity(record)]),
            q_ref=np.vstack([record.q_desired_rad, record.q_desired_rad[-1:]]),
            qd_ref=qd_ref,
        )
        cost, track, effort = rollout_cost(problem)
        return cost / n, track / n, effort / n

    def _reference_velocity(self, record: StepRecord) -> Vector:
        """(n + 1, 3) the reference's velocity along ``record``'s swing (the damper's target),
        kept for the record the optimiser is scoring (SLSQP asks for hundreds of costs)."""
        memo = self._velocity_memo
        if memo is None or memo[0] is not record:
            ctx = self.context
            assert ctx is not None
            _, qd, _ = ctx.gait.sample_many(record.phase)
            memo = self._velocity_memo = (record, np.vstack([qd, qd[-1:]]))
        return memo[1]

    def _initial_velocity(self, record: StepRecord) -> Vector:
        ctx = self.context
        assert ctx is not None
        _, qd, _ = ctx.gait.sample_many(record.phase[:1])
        return qd[0]

    def optimise(self, record: StepRecord, user_k: Vector, user_b: Vector) -> tuple[Vector, Vector]:
        """SLSQP over the actuated joints' stiffness (and damping) per sub-phase."""
        p = self.params
        joints = np.flatnonzero(self._active)
        n = len(joints)

        def unpack(x: Vector) -> tuple[Vector, Vector]:
            k = np.zeros((3, 2))
            b = self._damping.copy()
            k[joints] = x[: 2 * n].reshape(n, 2)
            if p.optimise_damping:
                b[joints] = x[2 * n :].reshape(n, 2)
            return k, b

        def cost(x: Vector) -> float:
            k, b = unpack(x)
            return self.predicted_cost(record, k, b, user_k, user_b)[0]

        x0 = self._stiffness[joints].ravel()
        bounds = [(0.0, p.stiffness_max_nm_per_rad)] * (2 * n)
        if p.optimise_damping:
            x0 = np.concatenate([x0, self._damping[joints].ravel()])
            bounds += [(0.0, p.damping_max_nms_per_rad)] * (2 * n)
        scale = max(cost(x0), 1e-12)
        result = minimize(
            lambda x: cost(x) / scale,
            x0,
            method="SLSQP",
            bounds=bounds,
            options={"maxiter": 50, "ftol": 1e-9},
        )
        best = result.x if result.fun <= cost(x0) / scale else x0
        k, b = unpack(np.clip(best, [lo for lo, _ in bounds], [hi for _, hi in bounds]))
        return k, b
