"""Impairment presets, participation, exoskeleton configurations and the range-of-motion table."""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.model.conventions import (
    HANGING_MODEL_RAD,
    clinical_deg_to_model_rad,
    model_rad_to_clinical_deg,
)
from controller.model.exoskeleton import CONFIGURATIONS, Exoskeleton, JointMode, range_of_motion_deg
from controller.system.patient import PRESETS, JointImpedance, Participation, Patient

# Seed 002 Table 6: stiffness ranges, sub-phase 1 / sub-phase 2.
TABLE_6 = {
    "severe": {
        "hip": ((90, 120), (50, 80)),
        "knee": ((60, 80), (30, 50)),
        "ankle": ((30, 40), (10, 20)),
    },
    "moderate": {
        "hip": ((120, 150), (80, 110)),
        "knee": ((80, 150), (50, 70)),
        "ankle": ((40, 50), (20, 30)),
    },
    "mild": {
        "hip": ((150, 180), (110, 140)),
        "knee": ((100, 120), (70, 90)),
        "ankle": ((50, 60), (30, 40)),
    },
}


@pytest.mark.parametrize("name", sorted(TABLE_6))
def test_presets_reproduce_table_6(name: str) -> None:
    for joint, ranges in TABLE_6[name].items():
        assert PRESETS[name][joint].stiffness_nm_per_rad == ranges


def test_presets_order_by_impairment_and_foot_drop_has_no_ankle_stiffness() -> None:
    def mean_k(name: str) -> float:
        return float(
            np.mean([PRESETS[name][j].stiffness_nm_per_rad for j in ("hip", "knee", "ankle")])
        )

    assert mean_k("severe") < mean_k("moderate") < mean_k("mild") < mean_k("healthy")
    assert PRESETS["foot-drop"]["ankle"].stiffness_nm_per_rad == ((0.0, 0.0), (0.0, 0.0))
    assert PRESETS["foot-drop"]["ankle"].damping_nms_per_rad == ((1.0, 1.0), (1.0, 1.0))


def test_draws_are_uniform_within_ranges() -> None:
    patient = Patient.from_preset("moderate")
    rng = np.random.default_rng(1)
    draws = np.array(
        [patient.draw(rng, [False, True, False]).stiffness_nm_per_rad for _ in range(2000)]
    )
    knee1 = draws[:, 1, 0]
    assert knee1.min() >= 80 and knee1.max() <= 150
    assert knee1.mean() == pytest.approx(115.0, abs=2.0)  # uniform on [80, 150]
    assert knee1.std() == pytest.approx(70 / np.sqrt(12), rel=0.05)


def test_passive_participation_zeroes_only_actuated_stiffness() -> None:
    patient = Patient.from_preset("mild", Participation.PASSIVE)
    imp = patient.draw(np.random.default_rng(0), [True, False, True])
    assert np.all(imp.stiffness_nm_per_rad[[0, 2]] == 0.0)
    assert np.all(imp.stiffness_nm_per_rad[1] > 0.0)
    np.testing.assert_array_equal(imp.damping_nms_per_rad[[0, 2]], 0.5)  # relaxed tissue
    np.testing.assert_array_equal(imp.damping_nms_per_rad[1], 5.0)  # the knee keeps its own


def test_patient_torque_is_the_impedance_law_of_its_sub_phase() -> None:
    patient = Patient.from_preset("foot-drop")
    imp = patient.draw(np.random.default_rng(0), [False, True, False])
    q, qd, qdes = np.array([0.1, -0.5, 1.4]), np.array([1.0, -2.0, 0.5]), np.array([0.2, -0.4, 1.6])
    for sub in (1, 2):
        k, b = imp.stiffness_nm_per_rad[:, sub - 1], imp.damping_nms_per_rad[:, sub - 1]
        np.testing.assert_allclose(imp.torque(sub, q, qd, qdes), k * (qdes - q) - b * qd)
    assert imp.torque(1, q, qd, qdes)[1] == pytest.approx(120 * 0.1 - 5 * -2.0)


@pytest.mark.parametrize(
    ("bad", "needle"),
    [
        (
            JointImpedance(((-1.0, 2.0), (1.0, 1.0)), ((1.0, 1.0), (1.0, 1.0))),
            "allowed range is 0-1000",
        ),
        (
            JointImpedance(((5.0, 2.0), (1.0, 1.0)), ((1.0, 1.0), (1.0, 1.0))),
            "low must not exceed high",
        ),
        (JointImpedance(((1.0, 2.0), (1.0, 1.0)), ((1.0, 1.0), (1.0, float("nan")))), "finite"),
    ],
)
def test_bad_impedances_are_refused(bad: JointImpedance, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        Patient.from_preset("mild", overrides={"knee": bad})


def test_bad_passive_damping_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"patient\.passive_damping_nms_per_rad"):
        Patient.from_preset("mild", passive_damping_nms_per_rad=-1.0)


def test_named_configurations() -> None:
    assert set(CONFIGURATIONS) == {"hip", "hip-knee", "knee-ankle", "ankle", "knee", "full"}
    knee = Exoskeleton.named("knee")
    assert knee.active_joints == ("knee",) and knee.present_joints == ("hip", "knee", "ankle")
    assert Exoskeleton.named("knee-ankle").worn_segments == (True, True, True)
    assert Exoskeleton.named("hip").worn_segments == (True, False, False)
    assert Exoskeleton.named("ankle").present_joints == ("ankle",)
    assert Exoskeleton(modes=("active", "absent", "passive")).name is None
    with pytest.raises(ConfigError, match="allowed configurations"):
        Exoskeleton.named("arm")
    with pytest.raises(ConfigError, match="at least one joint must be 'active'"):
        Exoskeleton(modes=(JointMode.PASSIVE, JointMode.ABSENT, JointMode.PASSIVE))


def test_range_of_motion_table_1() -> None:
    walking = range_of_motion_deg("walking")
    assert walking == {"hip": (-10.0, 25.0), "knee": (10.0, 60.0), "ankle": (-15.0, 10.0)}
    assert range_of_motion_deg("sit-to-stand")["knee"] == (10.0, 105.0)
    for task in ("stair-ascent", "stair-descent"):
        for low, high in range_of_motion_deg(task).values():
            assert low < high
    with pytest.raises(ConfigError, match="walking"):
        range_of_motion_deg("running")


def test_clinical_mapping_round_trips_and_puts_standing_at_zero() -> None:
    rng = np.random.default_rng(0)
    deg = rng.uniform(-60, 90, size=(50, 3))
    np.testing.assert_allclose(model_rad_to_clinical_deg(clinical_deg_to_model_rad(deg)), deg)
    # Standing straight, foot flat: thigh and shank hang down, foot points forward (+x).
    q = clinical_deg_to_model_rad([0.0, 0.0, 0.0])
    np.testing.assert_allclose(q, [-np.pi / 2, 0.0, np.pi / 2])
    # Hip flexion lifts the thigh forward; knee flexion swings the shank back.
    q = clinical_deg_to_model_rad([30.0, 0.0, 0.0])
    assert np.cos(q[0]) > 0  # knee in front of the hip
    q = clinical_deg_to_model_rad([0.0, 40.0, 0.0])
    assert np.cos(q[0] + q[1]) < 0  # ankle behind the knee
    np.testing.assert_allclose(model_rad_to_clinical_deg(HANGING_MODEL_RAD), [0.0, 0.0, -90.0])
