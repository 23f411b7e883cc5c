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

Each joint's suggestion carries a sentence for the therapist: the patient's estimated stiffness
in both swing sub-phases against :data:`REFERENCE_RANGE_NM_PER_RAD` (where no stiffness
support is needed) and the suggestion as a share of the support ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.control.base import STIFFNESS_CEILING_NM_PER_RAD, ControlContext
from controller.control.optimal import OptimalParameters, PerStepOptimal
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.impedance import SEED_DAMPING_ON
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

Vector = NDArray[np.float64]
_OPTIMUM = OptimalParameters()

SUBPHASE_NAMES = ("early swing", "late swing")
REFERENCE_RANGE_NM_PER_RAD: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "hip": ((150.0, 210.0), (110.0, 170.0)),
    "knee": ((100.0, 140.0), (70.0, 100.0)),
    "ankle": ((50.0, 70.0), (30.0, 50.0)),
}
"""The stiffness (N m/rad, sub-phase 1 / 2) of a patient who needs no stiffness help: from the
``mild`` preset's low end (seed 002 Table 6, case 3) to our ``healthy`` preset's high end."""

ALPHA = _OPTIMUM.alpha
BETA = _OPTIMUM.beta
"""The per-step optimum's own default weights and formulation (alpha 10^4, the 5 deg error
tolerance): a larger predicted error earns a stiffer robot, so the suggestion separates
patients. Knee exoskeleton, seeds 1-3, mild / moderate / severe: 36.8 / 42.4 / 51.0 N m/rad
(half-range over the seeds at most 0.2); full exoskeleton, hip 33.0 / 38.7 / 46.0, knee 31.0 /
34.4 / 41.4, ankle 40.3 / 46.2 / 52.6 (at most 0.8). Without the tolerance (alpha 3 10^3) the
knee got 18.1 / 19.8 / 20.1, a difference a therapist cannot act on."""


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


def _reason(joint: str, k_user: Vector, k_robot: float, ceiling: float) -> str:
    """One sentence for the therapist: the patient's stiffness in both swing sub-phases (always
    both, so the sentence does not change its subject from one assessment to the next), how it
    compares with :data:`REFERENCE_RANGE_NM_PER_RAD` (mild impairment or better), and the
    suggestion as a share of the support ceiling (a number, not a label: the optimum chose
    it from the whole prediction, not from this comparison)."""
    ranges = REFERENCE_RANGE_NM_PER_RAD[joint]
    below = [k_user[s] < ranges[s][0] for s in range(2)]
    measured = (
        f"{joint.capitalize()} stiffness {k_user[0]:.0f} N·m/rad in early swing, "
        f"{k_user[1]:.0f} in late swing"
    )
    lows = f"{ranges[0][0]:.0f} / {ranges[1][0]:.0f} N·m/rad"
    if all(below):
        verdict = f"below the range of mild impairment ({lows}) in both sub-phases"
    elif any(below):
        where = SUBPHASE_NAMES[below.index(True)]
        verdict = f"below the range of mild impairment ({lows}) in {where}"
    else:
        verdict = f"in the range of mild impairment or better ({lows} and above)"
    share = 100.0 * k_robot / ceiling if ceiling > 0.0 else 0.0
    return f"{measured}: {verdict}; suggested {k_robot:.0f} N·m/rad, {share:.0f} % of the ceiling."


def suggest_from_estimates(
    setup: SimulationSetup,
    stiffness_nm_per_rad: Vector,
    damping_nms_per_rad: Vector,
    steps_used: int,
    stiffness_max_nm_per_rad: float = STIFFNESS_CEILING_NM_PER_RAD,
    damping_nms_per_rad_setting: float = 2.0,
    alpha: float = ALPHA,
    beta: float = BETA,
    damping_on: str = SEED_DAMPING_ON,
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
        damping_on=damping_on,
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
            reason=_reason(joint, k_user[i], k, stiffness_max_nm_per_rad),
        )
    return Suggestion(joints, alpha, beta, k_user, b_user, steps_used)
