"""Stiffness MPC (seed 002 chapter 6): at every tick, the robot stiffness that best trades the
patient's tracking error against the robot's own torque over the next 50 ms.

Each tick:

1. the patient's torque is estimated from the measured signals (an estimator of
   :mod:`controller.estimation`, fed the torque the robot applied);
2. the leg is predicted ``horizon`` ticks ahead with the model (eq. 6.1), the robot's
   impedance law (6.2) and that estimate held, along the reference;
3. ``J(K) = sum_j alpha (q_d - q)^2 + beta tau_a^2`` over the actuated joints (6.3, 6.6) is
   lowered by projected gradient descent in ``[0, K_max]`` (6.4), warm-started from the last
   tick's stiffness;
4. the new stiffness is rate-limited (it never jumps) and the impedance law is applied.

The weights and limits can be changed between ticks (:meth:`StiffnessMPC.set_parameters`):
the whole change is validated first and refused as a whole, so the old values stay in force.
Every tick leaves an :class:`MpcExplanation` so a dashboard can say *why* stiffness moved.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.control.base import BaseController, ControlContext, passive_impedance, per_joint
from controller.control.rollout import projected_gradient_descent
from controller.errors import ConfigError
from controller.model.conventions import OFFSET_RAD
from controller.model.gait import ReferenceSample
from controller.model.impedance import impedance_torque
from controller.types import JointState
from controller.validation import check_ranges

Vector = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MpcParameters:
    """The tunable parameters of the stiffness MPC, validated as a whole.

    ``alpha`` weighs the squared tracking error (1/rad^2) and ``beta`` the squared robot torque
    (1/(N m)^2), per joint or one value for all; only their ratio shapes the optimum.

    Raises:
        ConfigError: a negative, non-finite or out-of-range value (the message names it).
    """

    alpha: float = 1.5e4
    beta: float = 1.0
    stiffness_max_nm_per_rad: float = 150.0
    damping_nms_per_rad: float = 2.0
    horizon: int = 10
    learning_rate: float = 2.0
    iterations: int = 10
    stiffness_rate_limit_nm_per_rad_s: float = 200.0
    substeps: int = 2

    def __post_init__(self) -> None:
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


class StiffnessMPC(BaseController):
    """Assist-as-needed stiffness by model-predictive control (``kind = "mpc"``).

    Args:
        alpha, beta, stiffness_max_nm_per_rad, damping_nms_per_rad, horizon, learning_rate,
            iterations, stiffness_rate_limit_nm_per_rad_s: see :class:`MpcParameters`.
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
        horizon: int = _DEFAULTS.horizon,
        learning_rate: float = _DEFAULTS.learning_rate,
        iterations: int = _DEFAULTS.iterations,
        stiffness_rate_limit_nm_per_rad_s: float = _DEFAULTS.stiffness_rate_limit_nm_per_rad_s,
        estimator: str = "observer",
    ) -> None:
        self.params = MpcParameters(
            alpha=alpha,
            beta=beta,
            stiffness_max_nm_per_rad=stiffness_max_nm_per_rad,
            damping_nms_per_rad=damping_nms_per_rad,
            horizon=horizon,
            learning_rate=learning_rate,
            iterations=iterations,
            stiffness_rate_limit_nm_per_rad_s=stiffness_rate_limit_nm_per_rad_s,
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

    # -- set-up ------------------------------------------------------------------------------

    def attach(self, context: ControlContext) -> None:
        super().attach(context)
        exo = context.exoskeleton
        self._active = exo.active_mask
        self._k = np.ascontiguousarray(context.model.constants)
        self._passive_k, self._passive_b = passive_impedance(exo)
        self._rest = OFFSET_RAD.copy()
        from controller.estimation.registry import make_estimator

        self._estimator = make_estimator(self.estimator_kind, context.model)
        self._apply_parameters()

    def _apply_parameters(self) -> None:
        p = self.params
        self._alpha = np.where(self._active, p.alpha, 0.0)
        self._beta = np.where(self._active, p.beta, 0.0)
        self._damping = np.where(self._active, p.damping_nms_per_rad, 0.0)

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
        self._apply_parameters()
        return new

    def reset(self) -> None:
        self._stiffness = np.minimum(self._initial, self.params.stiffness_max_nm_per_rad)
        self._last_tau = np.zeros(3)
        self.explanation = None

    def begin_step(self, index: int) -> None:
        """Each swing starts from toe-off with the estimator re-initialised (stance is not
        simulated, so its history ends here)."""
        self._needs_estimator_reset = True

    @property
    def stiffness_nm_per_rad(self) -> Vector:
        return (
            np.where(self._active, self._stiffness, 0.0) if self.context else self._stiffness.copy()
        )

    # -- the tick ----------------------------------------------------------------------------

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        if self.context is None:
            raise RuntimeError("StiffnessMPC.step: attach() the controller to a system first")
        ctx, p = self.context, self.params
        q, qd = state.q_rad, state.qd_rad_s
        if self._needs_estimator_reset:
            self._estimator.reset(q, qd)
            self._last_tau = np.zeros(3)
            self._needs_estimator_reset = False
        applied = self._last_tau + ctx.exoskeleton.passive_torque(q, qd)
        tau_user_hat = np.asarray(self._estimator.update(q, qd, applied, dt_s), dtype=float)
        horizon_phase = reference.phase + np.arange(p.horizon + 1) * (dt_s / ctx.gait.stride_time_s)
        q_ref, _, _ = ctx.gait.sample_many(np.minimum(horizon_phase, 1.0 - 1e-9))
        x0 = np.concatenate([q, qd])
        optimum, _cost, track, effort = projected_gradient_descent(
            self._k, x0, q_ref, self._stiffness, p.stiffness_max_nm_per_rad, self._active,
            self._damping, self._passive_k, self._passive_b, self._rest, tau_user_hat,
            self._alpha, self._beta, dt_s, p.substeps, p.learning_rate, p.iterations, 0.01,
        )  # fmt: skip
        max_change = p.stiffness_rate_limit_nm_per_rad_s * dt_s
        change = np.clip(optimum - self._stiffness, -max_change, max_change)
        limited = np.abs(optimum - self._stiffness) > max_change
        self._stiffness = np.where(self._active, self._stiffness + change, 0.0)
        tau = impedance_torque(self._stiffness, self._damping, reference.q_rad, q, qd)
        tau = np.where(self._active, tau, 0.0)
        self._last_tau = tau
        self.explanation = MpcExplanation(
            tracking_cost=float(track),
            effort_cost=float(effort),
            stiffness_nm_per_rad=self._stiffness.copy(),
            stiffness_change_sign=np.sign(np.round(change, 9)).astype(np.int8),
            rate_limited=limited & self._active,
            patient_torque_estimate_nm=tau_user_hat,
        )
        return tau
