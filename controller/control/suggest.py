"""Suggested assistance: robot settings from the patient's estimated impedance.

Therapists agree poorly on assistance settings, and no commercial system proposes any. Here the
patient's own stiffness and damping per joint and swing sub-phase (seed 002 eqs. 4.30-4.31,
estimated from what the encoders and the drive measured) go into the per-step optimum
(seed 002 §4.3, eq. 4.32, :class:`~controller.control.optimal.PerStepOptimal` with its
``assist`` cost), which chooses the robot stiffness and damping that keep that patient on the
reference with the least assistive torque. The two sub-phases' optima are merged into one
value per joint (weighted by how long each lasts), the form a session's settings take.

Where the estimates come from:

* :func:`controller.sim.assessment.assess`: a short assessment walk in simulation at low
  assistance (``exotutor suggest``);
* a session's stored per-step estimates (the server's ``GET /api/sessions/{id}/suggestion``),
  through :func:`suggest_from_estimates`.

Each joint's suggestion carries a sentence for the therapist: the sub-phase where the patient
is weakest against :data:`REFERENCE_RANGE_NM_PER_RAD` and what follows from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.control.base import STIFFNESS_CEILING_NM_PER_RAD, ControlContext
from controller.control.optimal import PerStepOptimal
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.impedance import SEED_DAMPING_ON
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

Vector = NDArray[np.float64]

SUBPHASE_NAMES = ("early swing", "late swing")
REFERENCE_RANGE_NM_PER_RAD: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "hip": ((150.0, 210.0), (110.0, 170.0)),
    "knee": ((100.0, 140.0), (70.0, 100.0)),
    "ankle": ((50.0, 70.0), (30.0, 50.0)),
}
"""The stiffness (N m/rad, sub-phase 1 / 2) of a patient who needs no stiffness help: from the
``mild`` preset's low end (seed 002 Table 6, case 3) to our ``healthy`` preset's high end."""

ALPHA = 3.0e3
BETA = 1.0
"""The per-step optimum's weights here. Its default alpha (10^3, seed 002 §5.2's scale) asks
5-7 N m/rad of any knee under the assist cost, too little to set a session by; 3 10^3 lands
near the MPC's stiffness for the same patients (knee 17-20, hip 18-27 N m/rad from healthy to
severe) and keeps the ordering at every joint; at 10^4 the ankle saturates at K_max."""
SUGGESTION_LAW: dict[str, Any] = {"error_tolerance_deg": 0.0, "damping_on": SEED_DAMPING_ON}
"""The optimum's formulation the weights above were chosen for: no error tolerance, and the
damper on the joint's velocity, the law of the ``fixed`` controller the suggestion is applied
with (its default), so the suggested stiffness is the one that law needs."""


@dataclass(frozen=True, slots=True)
class JointSuggestion:
    """One actuated joint's suggested settings and why."""

    stiffness_nm_per_rad: float
    damping_nms_per_rad: float
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "stiffness_nm_per_rad": self.stiffness_nm_per_rad,
            "damping_nms_per_rad": self.damping_nms_per_rad,
            "reason": self.reason,
        }


@dataclass(frozen=True, slots=True)
class Suggestion:
    """Suggested settings per actuated joint, the weights they were derived with, and the
    patient's estimated impedance (per joint: sub-phase 1, sub-phase 2)."""

    joints: dict[str, JointSuggestion]
    alpha: float
    beta: float
    estimated_stiffness_nm_per_rad: Vector  # (3, 2)
    estimated_damping_nms_per_rad: Vector  # (3, 2)
    steps_used: int

    def as_dict(self) -> dict[str, Any]:
        """The JSON of ``exotutor suggest --json`` and of the server's suggestion."""
        return {
            "joints": {j: s.as_dict() for j, s in self.joints.items()},
            "alpha": self.alpha,
            "beta": self.beta,
            "estimated": {
                "steps": self.steps_used,
                "joints": {
                    j: {
                        "stiffness_nm_per_rad": _pair(self.estimated_stiffness_nm_per_rad[i]),
                        "damping_nms_per_rad": _pair(self.estimated_damping_nms_per_rad[i]),
                    }
                    for i, j in enumerate(JOINTS)
                    if np.all(np.isfinite(self.estimated_stiffness_nm_per_rad[i]))
                },
            },
        }


def _pair(x: Vector) -> list[float]:
    return [float(x[0]), float(x[1])]


def reference_record(setup: SimulationSetup) -> StepRecord:
    """A swing on the reference, for the prediction's timing and sub-phases."""
    grid = setup.reference_grid()
    q_d = np.array([r.q_rad for r in grid.references])
    n = len(grid.references)
    return StepRecord(
        index=0,
        t_s=np.arange(n, dtype=np.float64) * setup.dt_s,
        phase=grid.tick_phase.copy(),
        subphase=grid.tick_subphase.copy(),
        q_rad=q_d.copy(),
        qd_rad_s=np.array([r.qd_rad_s for r in grid.references]),
        q_desired_rad=q_d,
        tau_robot_nm=np.zeros((n, 3)),
    )


def _reason(joint: str, k_user: Vector, k_robot: float) -> str:
    """Where the patient is weakest against the reference range, and what follows."""
    ranges = REFERENCE_RANGE_NM_PER_RAD[joint]
    shortfall = [ranges[s][0] - k_user[s] for s in range(2)]
    s = int(np.argmax(shortfall))
    low, high = ranges[s]
    where = f"{joint} stiffness in {SUBPHASE_NAMES[s]} {k_user[s]:.0f} N·m/rad"
    if shortfall[s] > 0.0:
        return (
            f"{where}, below the healthy range {low:.0f}–{high:.0f}: assist ({k_robot:.0f} N·m/rad)"
        )
    return (
        f"{where}, within or above the healthy range {low:.0f}–{high:.0f}: little assistance "
        f"({k_robot:.0f} N·m/rad)"
    )


def suggest_from_estimates(
    setup: SimulationSetup,
    stiffness_nm_per_rad: Vector,
    damping_nms_per_rad: Vector,
    steps_used: int,
    stiffness_max_nm_per_rad: float = STIFFNESS_CEILING_NM_PER_RAD,
    damping_nms_per_rad_setting: float = 2.0,
    alpha: float = ALPHA,
    beta: float = BETA,
) -> Suggestion:
    """Settings for the patient whose impedance (3 joints x 2 sub-phases; NaN: not estimated)
    is given, on ``setup``'s exoskeleton, leg and gait, within the given bounds.

    Raises:
        ConfigError: no finite estimate at an actuated joint.
    """
    k_user = np.asarray(stiffness_nm_per_rad, dtype=float).reshape(3, 2)
    b_user = np.asarray(damping_nms_per_rad, dtype=float).reshape(3, 2)
    exo = setup.exoskeleton
    for i, joint in enumerate(JOINTS):
        if exo.active_mask[i] and not np.all(np.isfinite(k_user[i])):
            raise ConfigError(
                f"suggestion: no estimate of the patient's {joint} impedance; walk a few steps "
                "with the encoders on first"
            )
    optimum = PerStepOptimal(
        alpha=alpha,
        beta=beta,
        stiffness_nm_per_rad=min(30.0, stiffness_max_nm_per_rad),
        stiffness_max_nm_per_rad=stiffness_max_nm_per_rad,
        damping_nms_per_rad=damping_nms_per_rad_setting,
        **SUGGESTION_LAW,
    )
    optimum.attach(ControlContext(setup.leg_model(), setup.gait, exo, setup.dt_s))
    record = reference_record(setup)
    k_robot, b_robot = optimum.optimise(
        record, np.nan_to_num(np.clip(k_user, 0.0, None)), np.nan_to_num(np.clip(b_user, 0.0, None))
    )
    share = np.array([np.mean(record.subphase == 1), np.mean(record.subphase == 2)])
    joints = {}
    for i, joint in enumerate(JOINTS):
        if not exo.active_mask[i]:
            continue
        k = float(k_robot[i] @ share)
        joints[joint] = JointSuggestion(
            stiffness_nm_per_rad=round(k, 1),
            damping_nms_per_rad=round(float(b_robot[i] @ share), 2),
            reason=_reason(joint, k_user[i], k),
        )
    return Suggestion(joints, alpha, beta, k_user, b_user, steps_used)
