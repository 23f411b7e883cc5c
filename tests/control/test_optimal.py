"""Per-step optimal impedance: the seed's §5.2 shape, bounds, and the SLSQP result."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.optimal import SEED_STUDY_SETTINGS, PerStepOptimal
from controller.errors import ConfigError
from controller.model.exoskeleton import Exoskeleton
from controller.sim.metrics import assistive_torque_rms_nm, average, joint_metrics
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup

STEPS = 14


@pytest.fixture(scope="module")
def cases() -> dict:
    """Seed 002 §5.2: three joints actuated, three impairment levels, per-step optimum."""
    out = {}
    for preset in ("severe", "moderate", "mild"):
        setup = SimulationSetup(
            exoskeleton=Exoskeleton.named("full"), patient=Patient.from_preset(preset), seed=1
        )
        controller = PerStepOptimal()
        result = Simulator(setup, controller).run(STEPS)
        per_joint = joint_metrics(
            result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm
        )
        out[preset] = (average(per_joint, ("hip", "knee", "ankle")), controller, result)
    return out


def test_more_impaired_patients_get_more_robot_torque(cases: dict) -> None:
    # The assistance is the spring part K_r (q_d - q); the damper's -B_r q' (2 N m s/rad by
    # default) is larger for the milder patient, who moves faster (see assistive_torque_rms_nm).
    tau = {
        p: assistive_torque_rms_nm(r.q_desired_rad, r.q_rad, r.robot_stiffness_nm_per_rad).mean()
        for p, (_, _, r) in cases.items()
    }
    assert tau["severe"] > tau["moderate"] > tau["mild"]


def test_seed_cost_inverts_the_knee_at_the_default_damping() -> None:
    """The cause the assist cost removes: with damping, eq. 4.32's whole-torque effort is lowest
    where the spring cancels the damper, so the patient who tracks better gets the stiffer knee
    in sub-phase 2; the assist cost gives the weaker patient more there (both at the seed's
    weights and damping law)."""
    late_knee = {}
    for cost in ("seed", "assist"):
        for preset in ("mild", "severe"):
            setup = SimulationSetup(
                exoskeleton=Exoskeleton.named("knee"), patient=Patient.from_preset(preset), seed=1
            )
            controller = PerStepOptimal(cost=cost, **SEED_STUDY_SETTINGS)
            Simulator(setup, controller).run(8)
            late_knee[(cost, preset)] = np.array(controller.history[-4:])[:, 1, :].mean(axis=0)
    assert late_knee[("seed", "mild")][1] > late_knee[("seed", "severe")][1]
    assert late_knee[("assist", "severe")].mean() > late_knee[("assist", "mild")].mean()


def test_optimum_respects_bounds_and_changes_with_the_patient(cases: dict) -> None:
    for _, controller, _ in cases.values():
        k = np.array(controller.history)
        assert np.all(k >= 0.0) and np.all(k <= controller.params.stiffness_max_nm_per_rad)
        assert not np.allclose(k[-1], k[0])  # it moved away from the initial 30 N m/rad
    k_severe = np.array(cases["severe"][1].history[-5:]).mean()
    k_mild = np.array(cases["mild"][1].history[-5:]).mean()
    assert k_severe > k_mild


def test_estimated_patient_stiffness_orders_like_the_truth(cases: dict) -> None:
    # Table 6's hip ranges do not overlap (the knee's do: moderate [80, 150] vs mild [100, 120]).
    estimated = {p: cases[p][1].patient_estimate[0][0, 0] for p in cases}  # hip, sub-phase 1
    assert estimated["severe"] < estimated["moderate"] < estimated["mild"]
    for preset, (_, controller, result) in cases.items():
        truth = result.patient_stiffness_nm_per_rad.mean(axis=0)
        # While the robot assists every joint (seed Table 7 reached 1-30 % here).
        np.testing.assert_allclose(controller.patient_estimate[0], truth, rtol=0.15, err_msg=preset)


def test_slsqp_improves_the_predicted_cost(cases: dict) -> None:
    _, controller, result = cases["moderate"]
    record_k = controller.history[-1]
    k_user, b_user = controller.patient_estimate
    from controller.types import StepRecord

    record = StepRecord(
        index=0,
        t_s=result.t_s[-1],
        phase=result.phase,
        subphase=result.subphase,
        q_rad=result.q_measured_rad[-1],
        qd_rad_s=result.qd_measured_rad_s[-1],
        q_desired_rad=result.q_desired_rad,
        tau_robot_nm=result.tau_robot_nm[-1],
    )
    damping = np.full((3, 2), controller.params.damping_nms_per_rad)
    optimum = controller.predicted_cost(record, record_k, damping, k_user, b_user)[0]
    for scale in (0.5, 2.0):
        other = np.clip(record_k * scale, 0.0, controller.params.stiffness_max_nm_per_rad)
        assert (
            controller.predicted_cost(record, other, damping, k_user, b_user)[0] >= optimum * 0.999
        )


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"controller\.alpha"):
        PerStepOptimal(alpha=-1.0)
    with pytest.raises(ConfigError, match=r"controller\.stiffness_nm_per_rad"):
        PerStepOptimal(stiffness_nm_per_rad=400.0)
