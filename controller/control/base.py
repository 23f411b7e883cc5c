"""The controller interface every assistance strategy implements, and the simple ones.

One step method, so the closed loop reads like the block diagram::

    tau = controller.step(measured_state, reference, dt_s)

Controllers compute a torque for each of the three joints; the exoskeleton applies it only
at *active* joints (the simulator and the hardware path mask it, never the controller).
Strategies are chosen by name through :func:`make_controller`, which imports lazily so the
heavy ones (SQP, MPC) cost nothing until used; :func:`check_controller_acts` refuses one that
could not act on the chosen exoskeleton at all (scenario files, the simulate CLI, the session
API).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference, ReferenceSample
from controller.model.impedance import (
    SEED_DAMPING_ON,
    check_damping_on,
    damping_target,
    impedance_torque,
)
from controller.registry import Registry
from controller.types import JointState, StepRecord

STIFFNESS_LIMIT_NM_PER_RAD = 500.0
STIFFNESS_CEILING_NM_PER_RAD = 150.0
"""The optimising controllers' default support ceiling: the stiffness counted as 100 %
assistance on the screen and in the report, N·m/rad."""
DAMPING_LIMIT_NMS_PER_RAD = 50.0


@dataclass(frozen=True, slots=True)
class ControlContext:
    """What a model-based controller may know of the system it drives.

    The leg model and the exoskeleton are the engineer's knowledge (identified segments, the
    passive joints' springs); the patient's impedance is *not* here: it has to be estimated.
    """

    model: LegModel
    gait: GaitReference
    exoskeleton: Exoskeleton
    dt_s: float


@runtime_checkable
class Controller(Protocol):
    """What the simulator and the real-time loop call."""

    kind: str

    def attach(self, context: ControlContext) -> None:
        """Learn the system before the first tick (called once by the runner)."""

    def reset(self) -> None:
        """Forget everything learned: a new session starts."""

    def begin_step(self, index: int) -> None:
        """A swing phase starts (after toe-off)."""

    def step(
        self, state: JointState, reference: ReferenceSample, dt_s: float
    ) -> NDArray[np.float64]:
        """Joint torques (N m, model convention, shape (3,)) for this tick."""
        ...

    def end_step(self, record: StepRecord) -> None:
        """A swing phase ended (heel strike), with what was measured during it."""

    @property
    def stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        """The robot stiffness in force now, per joint (zeros for a torque-only strategy)."""
        ...


class BaseController:
    """Default hooks for controllers that do not learn between steps."""

    kind = "base"
    context: ControlContext | None = None

    def attach(self, context: ControlContext) -> None:
        """Keep the context; model-based controllers precompute from it."""
        self.context = context

    def reset(self) -> None:
        """Nothing is learned, so nothing is forgotten."""

    def begin_step(self, index: int) -> None:
        """Nothing changes at toe-off."""

    def end_step(self, record: StepRecord) -> None:
        """Nothing is learned from a finished step."""

    @property
    def stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        return np.zeros(3)


class Transparent(BaseController):
    """Zero torque: the robot only follows (the baseline against which help is measured)."""

    kind = "transparent"

    def step(
        self, state: JointState, reference: ReferenceSample, dt_s: float
    ) -> NDArray[np.float64]:
        return np.zeros(3)


def per_joint(
    value: float | ArrayLike, name: str, limit: float, limit_name: str | None = None
) -> NDArray[np.float64]:
    """One number for every joint, or one per joint, checked against ``[0, limit]``.

    Raises:
        ConfigError: a non-finite or out-of-range value, naming ``controller.<name>`` (and the
            parameter that sets the limit, when there is one).
    """
    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or np.any(arr > limit):
        source = f" (controller.{limit_name})" if limit_name else ""
        raise ConfigError(f"controller.{name} = {value!s}: allowed range is 0-{limit:g}{source}")
    return arr


def passive_impedance(exoskeleton: Exoskeleton) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Spring and damper of each passive joint (zero elsewhere): what model-based controllers
    add to their prediction so the passive joints move as they really do."""
    mask = exoskeleton.passive_mask
    return (
        np.where(mask, exoskeleton.passive.stiffness_nm_per_rad, 0.0),
        np.where(mask, exoskeleton.passive.damping_nms_per_rad, 0.0),
    )


class FixedImpedance(BaseController):
    """The robot's impedance law with constant gains (seed 002 eq. 4.33):

        tau_a = K_r (q_d - q) - B_r q'

    Stiffness and damping are one number for every joint or one per joint. ``damping_on``:
    ``velocity`` (the seed's law above, the default here: a therapist's fixed setting keeps
    its meaning) or ``velocity_error``, ``B_r (q'_d - q')`` (:mod:`controller.model.impedance`).
    """

    kind = "fixed"

    def __init__(
        self,
        stiffness_nm_per_rad: float | ArrayLike = 30.0,
        damping_nms_per_rad: float | ArrayLike = 2.0,
        damping_on: str = SEED_DAMPING_ON,
    ) -> None:
        self.damping_on = check_damping_on(damping_on)
        self._k = per_joint(
            stiffness_nm_per_rad, "stiffness_nm_per_rad", STIFFNESS_LIMIT_NM_PER_RAD
        )
        self._b = per_joint(damping_nms_per_rad, "damping_nms_per_rad", DAMPING_LIMIT_NMS_PER_RAD)

    @property
    def stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        return self._k.copy()

    @property
    def damping_nms_per_rad(self) -> NDArray[np.float64]:
        return self._b.copy()

    def step(
        self, state: JointState, reference: ReferenceSample, dt_s: float
    ) -> NDArray[np.float64]:
        return impedance_torque(
            self._k,
            self._b,
            reference.q_rad,
            state.q_rad,
            state.qd_rad_s,
            damping_target(self.damping_on, reference.qd_rad_s),
        )


CONTROLLER_KINDS = Registry(
    "controller.kind",
    {
        "transparent": "controller.control.base:Transparent",
        "fixed": "controller.control.base:FixedImpedance",
        "optimal": "controller.control.optimal:PerStepOptimal",
        "mpc": "controller.control.mpc:StiffnessMPC",
        "oscillator": "controller.control.hip_assist:OscillatorController",
    },
    param_prefix="controller",
)
"""Every controller a session or scenario may name."""


def controller_class(kind: str) -> type[Any]:
    """The class of controller ``kind`` (imported now).

    Raises:
        ConfigError: an unknown kind.
    """
    return CONTROLLER_KINDS.resolve(kind)


def make_controller(kind: str, params: Mapping[str, Any] | None = None) -> Controller:
    """Build a controller by name with keyword parameters.

    Raises:
        ConfigError: an unknown kind, or parameters the kind does not take or accept.
    """
    controller: Controller = CONTROLLER_KINDS.build(kind, **dict(params or {}))
    return controller


def controller_joints(kind: str) -> tuple[str, ...]:
    """The joints controller ``kind`` can drive (its class's ``acts_on``; every joint when it
    names none).

    Raises:
        ConfigError: an unknown kind.
    """
    return tuple(getattr(controller_class(kind), "acts_on", JOINTS))


def check_controller_acts(kind: str, exoskeleton: Exoskeleton) -> None:
    """Refuse a controller that could not act on ``exoskeleton``: none of the joints it
    drives is active there (the ``oscillator`` on a knee-only exoskeleton would apply no
    torque at all, with nothing to say so).

    Raises:
        ConfigError: naming the controller, the joints it needs and those the exoskeleton drives.
    """
    needs = controller_joints(kind)
    active = exoskeleton.active_joints
    if any(joint in active for joint in needs):
        return
    name = exoskeleton.name or "custom"
    raise ConfigError(
        f"controller.kind = {kind!r}: it drives only the {' or '.join(needs)} joint, which the "
        f"{name!r} exoskeleton does not actuate (it actuates: {', '.join(active)}); choose an "
        f"exoskeleton with an active {' or '.join(needs)} joint, or another controller"
    )
