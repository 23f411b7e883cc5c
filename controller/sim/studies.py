"""The seed's assist-as-needed studies, re-run in our simulator.

* :func:`seed_table_10`: seed 002 §7 / Table 10 — knee actuated, a healthy subject walking at
  1.9 km/h, active and passive in swing, under the adaptive stiffness (MPC) and fixed
  K = 80 and K = 20 N m/rad (damping zero, as in the seed's fixed trials).
* :func:`seed_5_2`: seed 002 §5.2 / Tables 7-9 — all three joints actuated, the three
  impairment levels of Table 6, per-step optimal stiffness.

Each returns plain data (for ``--json``) and :func:`markdown_table_10` / :func:`markdown_5_2`
render ours next to the seed's numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.control.base import Controller, FixedImpedance
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import Exoskeleton
from controller.model.impedance import SEED_DAMPING_ON
from controller.sim.metrics import average, joint_metrics
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.result import SimulationResult
from controller.system.setup import SimulationSetup

ProgressCallback = Callable[[str], None]

# Seed 002 Table 10 (experiment, knee): trial -> participation -> metric.
SEED_TABLE_10: dict[str, dict[str, dict[str, float]]] = {
    "mpc": {
        "active": {"e_rms_deg": 4.66, "tau_user_rms_nm": 4.72, "tau_robot_rms_nm": 2.31},
        "passive": {"e_rms_deg": 7.18, "tau_user_rms_nm": 3.65, "tau_robot_rms_nm": 7.81},
    },
    "fixed-80": {
        "active": {"e_rms_deg": 2.77, "tau_user_rms_nm": 4.16, "tau_robot_rms_nm": 3.87},
        "passive": {"e_rms_deg": 4.49, "tau_user_rms_nm": 2.60, "tau_robot_rms_nm": 6.77},
    },
    "fixed-20": {
        "active": {"e_rms_deg": 7.63, "tau_user_rms_nm": 5.43, "tau_robot_rms_nm": 2.66},
        "passive": {"e_rms_deg": 12.21, "tau_user_rms_nm": 3.61, "tau_robot_rms_nm": 4.26},
    },
}
SEED_TABLE_10_STIFFNESS = {"active": 28.0, "passive": 62.0}  # converged K_K, N m/rad (§7.2)

# Seed 002 Table 9 (simulation, three joints, last 10 steps).
SEED_TABLE_9 = {
    "severe": {"e_rms_deg": 0.1177, "tau_user_rms_nm": 3.0158, "tau_robot_rms_nm": 0.5229},
    "moderate": {"e_rms_deg": 0.0969, "tau_user_rms_nm": 3.3574, "tau_robot_rms_nm": 0.3886},
    "mild": {"e_rms_deg": 0.0820, "tau_user_rms_nm": 3.6589, "tau_robot_rms_nm": 0.3915},
}
# Seed 002 Table 8: mean optimal K_r (N m/rad), joint -> (sub-phase 1, sub-phase 2).
SEED_TABLE_8 = {
    "severe": {"hip": (9.9615, 6.1864), "knee": (11.3816, 32.8469), "ankle": (28.0112, 20.4938)},
    "moderate": {"hip": (11.6867, 7.4535), "knee": (13.6764, 37.8772), "ankle": (23.6580, 15.5601)},
    "mild": {"hip": (13.7786, 8.9469), "knee": (16.4703, 43.4666), "ankle": (19.0807, 8.9934)},
}
# Seed 002 Table 7: mean estimated patient stiffness (N m/rad), joint -> (sub-phase 1, 2).
SEED_TABLE_7_K = {
    "severe": {"hip": (105.2771, 68.2784), "knee": (59.8359, 37.6504), "ankle": (23.4233, 2.5883)},
    "moderate": {
        "hip": (132.4144, 111.4104),
        "knee": (81.0858, 56.5833),
        "ankle": (35.5961, 18.6004),
    },
    "mild": {"hip": (163.9454, 114.1971), "knee": (103.4328, 77.2784), "ankle": (47.9501, 29.2075)},
}


@dataclass(frozen=True, slots=True)
class TrialResult:
    """One simulated trial: headline metrics of the actuated joints and the stiffness."""

    metrics: dict[str, float]
    per_joint: dict[str, dict[str, float]]
    stiffness_per_step_nm_per_rad: list[list[float]]  # mean robot stiffness per step, per joint
    stiffness_final_nm_per_rad: list[float]


def _trial(
    setup: SimulationSetup, controller: Controller, steps: int
) -> tuple[TrialResult, SimulationResult]:
    result = Simulator(setup, controller).run(steps)
    per_joint = joint_metrics(
        result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm
    )
    k = result.robot_stiffness_nm_per_rad
    trial = TrialResult(
        metrics=average(per_joint, setup.exoskeleton.active_joints).as_dict(),
        per_joint={j: per_joint[j].as_dict() for j in setup.exoskeleton.active_joints},
        stiffness_per_step_nm_per_rad=k.mean(axis=1).tolist(),
        stiffness_final_nm_per_rad=k[-1, -1].tolist(),
    )
    return trial, result


def seed_table_10(
    steps: int = 60,
    seed: int = 1,
    progress: ProgressCallback | None = None,
    cost: str = "seed",
    damping_nms_per_rad: float = 0.0,
) -> dict[str, Any]:
    """Seed 002 Table 10 in simulation (see the module docstring).

    ``cost`` is the MPC's formulation (``seed``: eq. 6.3 as the seed ran it; ``assist``: the
    product's default) and ``damping_nms_per_rad`` the robot damping of every trial (the
    seed's fixed trials had none; the product's MPC default is 2).

    Raises:
        ConfigError: an unknown cost or a damping outside 0-50.
    """
    from controller.control.mpc import (
        StiffnessMPC,  # the MPC pulls in compiled kernels: import late
    )

    b = damping_nms_per_rad

    def mpc() -> StiffnessMPC:  # the seed's damping law: its Table 10 reproduced unchanged
        return StiffnessMPC(cost=cost, damping_nms_per_rad=b, damping_on=SEED_DAMPING_ON)

    mpc()  # refuse bad values before simulating
    trials: dict[str, Callable[[], Controller]] = {
        "mpc": mpc,
        "fixed-80": lambda: FixedImpedance(80.0, b),
        "fixed-20": lambda: FixedImpedance(20.0, b),
    }
    out: dict[str, Any] = {
        "steps": steps,
        "seed": seed,
        "preset": "healthy",
        "cost": cost,
        "damping_nms_per_rad": b,
        "trials": {},
    }
    for name, make in trials.items():
        out["trials"][name] = {}
        for participation in ("active", "passive"):
            if progress is not None:
                progress(f"{name}, {participation}")
            setup = SimulationSetup(
                exoskeleton=Exoskeleton.named("knee"),
                patient=Patient.from_preset("healthy", participation),
                seed=seed,
            )
            trial, _ = _trial(setup, make(), steps)
            out["trials"][name][participation] = {
                **trial.metrics,
                "stiffness_final_nm_per_rad": trial.stiffness_final_nm_per_rad[1],
                "stiffness_mean_last10_nm_per_rad": float(
                    np.mean([s[1] for s in trial.stiffness_per_step_nm_per_rad[-10:]])
                ),
                "stiffness_per_step_nm_per_rad": [
                    s[1] for s in trial.stiffness_per_step_nm_per_rad
                ],
            }
    out["seed_table_10"] = SEED_TABLE_10
    out["seed_converged_stiffness_nm_per_rad"] = SEED_TABLE_10_STIFFNESS
    return out


def markdown_table_10(study: dict[str, Any]) -> str:
    """Our Table 10 next to the seed's, as a Markdown table."""
    names = {"mpc": "adaptive K (MPC)", "fixed-80": "K = 80", "fixed-20": "K = 20"}
    metrics = {
        "e_rms_deg": "E_RMS (deg)",
        "tau_user_rms_nm": "τ_user RMS (N·m)",
        "tau_robot_rms_nm": "τ_K RMS (N·m)",
    }
    header = ["metric"] + [
        f"{names[t]} {p}" for t in study["trials"] for p in ("active", "passive")
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for key, label in metrics.items():
        ours = [
            f"{study['trials'][t][p][key]:.2f}"
            for t in study["trials"]
            for p in ("active", "passive")
        ]
        seed = [
            f"{SEED_TABLE_10[t][p][key]:.2f}"
            for t in study["trials"]
            for p in ("active", "passive")
        ]
        lines.append(f"| {label}, ours | " + " | ".join(ours) + " |")
        lines.append(f"| {label}, seed | " + " | ".join(seed) + " |")
    mpc = study["trials"]["mpc"]
    lines.append("")
    lines.append(
        f"MPC cost {study.get('cost', 'seed')!r}, robot damping "
        f"{study.get('damping_nms_per_rad', 0.0):g} N·m·s/rad in every trial."
    )
    lines.append(
        "Adaptive stiffness, mean of the last 10 steps (final): active "
        f"{mpc['active']['stiffness_mean_last10_nm_per_rad']:.1f} "
        f"({mpc['active']['stiffness_final_nm_per_rad']:.1f}) N·m/rad, passive "
        f"{mpc['passive']['stiffness_mean_last10_nm_per_rad']:.1f} "
        f"({mpc['passive']['stiffness_final_nm_per_rad']:.1f}) N·m/rad; seed: converged to "
        f"{SEED_TABLE_10_STIFFNESS['active']:.0f} (active) and "
        f"{SEED_TABLE_10_STIFFNESS['passive']:.0f} (passive)."
    )
    return "\n".join(lines)


def seed_5_2(
    steps: int = 30, seed: int = 1, progress: ProgressCallback | None = None, cost: str = "assist"
) -> dict[str, Any]:
    """Seed 002 §5.2 in simulation: per-step optimal stiffness, three joints, three levels.

    ``cost`` is the per-step optimum's effort term: ``assist`` (the product's default, as
    docs/reproducing-the-seed.md reports it) or ``seed`` (eq. 4.32 as the seed ran it)."""
    from controller.control.optimal import SEED_STUDY_SETTINGS, PerStepOptimal

    PerStepOptimal(cost=cost, **SEED_STUDY_SETTINGS)  # refuse a bad value before simulating
    out: dict[str, Any] = {"steps": steps, "seed": seed, "cost": cost, "cases": {}}
    for preset in ("severe", "moderate", "mild"):
        if progress is not None:
            progress(preset)
        setup = SimulationSetup(
            exoskeleton=Exoskeleton.named("full"), patient=Patient.from_preset(preset), seed=seed
        )
        controller = PerStepOptimal(cost=cost, **SEED_STUDY_SETTINGS)
        trial, result = _trial(setup, controller, steps)
        last = np.array(controller.history[-10:])  # (10, 3, 2)
        estimate = controller.patient_estimate
        true_k = result.patient_stiffness_nm_per_rad.mean(axis=0)
        case: dict[str, Any] = {
            **trial.metrics,
            "per_joint": trial.per_joint,
            "robot_stiffness_mean_nm_per_rad": {
                j: last[:, i, :].mean(axis=0).tolist() for i, j in enumerate(JOINTS)
            },
            "patient_stiffness_true_mean_nm_per_rad": {
                j: true_k[i].tolist() for i, j in enumerate(JOINTS)
            },
        }
        if estimate is not None:
            case["patient_stiffness_estimated_mean_nm_per_rad"] = {
                j: estimate[0][i].tolist() for i, j in enumerate(JOINTS)
            }
            case["patient_damping_estimated_mean_nms_per_rad"] = {
                j: estimate[1][i].tolist() for i, j in enumerate(JOINTS)
            }
        out["cases"][preset] = case
    out["seed_table_7_stiffness"] = SEED_TABLE_7_K
    out["seed_table_8"] = SEED_TABLE_8
    out["seed_table_9"] = SEED_TABLE_9
    return out


def markdown_5_2(study: dict[str, Any]) -> str:
    """Our Tables 7-9 next to the seed's, as Markdown."""
    lines = ["**Table 9** (last 10 steps, mean of the three joints)", ""]
    lines += [
        "| case | E_RMS (deg) ours / seed | τ_user RMS (N·m) ours / seed | τ_a RMS (N·m) ours / seed |"
    ]
    lines += ["| --- | --- | --- | --- |"]
    for case, m in study["cases"].items():
        s = SEED_TABLE_9[case]
        lines.append(
            f"| {case} | {m['e_rms_deg']:.3f} / {s['e_rms_deg']:.4f} | "
            f"{m['tau_user_rms_nm']:.2f} / {s['tau_user_rms_nm']:.2f} | "
            f"{m['tau_robot_rms_nm']:.2f} / {s['tau_robot_rms_nm']:.2f} |"
        )
    lines += ["", "**Table 8** (mean optimal K_r, N·m/rad, sub-phase 1 / 2)", ""]
    lines += ["| case | joint | ours | seed |", "| --- | --- | --- | --- |"]
    for case, m in study["cases"].items():
        for joint in JOINTS:
            k1, k2 = m["robot_stiffness_mean_nm_per_rad"][joint]
            s1, s2 = SEED_TABLE_8[case][joint]
            lines.append(f"| {case} | {joint} | {k1:.1f} / {k2:.1f} | {s1:.1f} / {s2:.1f} |")
    lines += ["", "**Table 7** (mean patient stiffness, N·m/rad, sub-phase 1 / 2)", ""]
    lines += ["| case | joint | true (drawn) | estimated, ours | estimated, seed |"]
    lines += ["| --- | --- | --- | --- | --- |"]
    for case, m in study["cases"].items():
        for joint in JOINTS:
            t1, t2 = m["patient_stiffness_true_mean_nm_per_rad"][joint]
            est = m.get("patient_stiffness_estimated_mean_nm_per_rad", {}).get(joint)
            e = f"{est[0]:.1f} / {est[1]:.1f}" if est else "—"
            s1, s2 = SEED_TABLE_7_K[case][joint]
            lines.append(f"| {case} | {joint} | {t1:.1f} / {t2:.1f} | {e} | {s1:.1f} / {s2:.1f} |")
    return "\n".join(lines)
