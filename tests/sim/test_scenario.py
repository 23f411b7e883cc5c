"""Scenario files: the issue's example, fallbacks, overrides and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.model.exoskeleton import JointMode
from controller.sim.scenario import ScenarioError, load_scenario
from tests.paths import SCENARIOS

ISSUE_EXAMPLE = """
seed = 7
steps = 40
[subject]
mass_kg = 85.0
height_m = 1.77
[exoskeleton]
hip = "passive"
knee = "active"
ankle = "passive"
[gait]
speed_kmh = 1.9
[patient]
participation = "active"
[patient.knee]
stiffness_nm_per_rad = [120, 80]      # sub-phase 1, sub-phase 2; each may be [low, high]
damping_nms_per_rad = [5, 5]
[patient.ankle]
stiffness_nm_per_rad = [60, 40]
damping_nms_per_rad = [1, 1]
[controller]
kind = "fixed"
stiffness_nm_per_rad = 30
damping_nms_per_rad = 2
"""


@pytest.fixture
def example(tmp_path: Path) -> Path:
    path = tmp_path / "example.toml"
    path.write_text(ISSUE_EXAMPLE)
    return path


def test_the_issue_example_loads(example: Path) -> None:
    sc = load_scenario(example)
    assert sc.steps == 40 and sc.setup.seed == 7
    assert sc.setup.exoskeleton.modes == (JointMode.PASSIVE, JointMode.ACTIVE, JointMode.PASSIVE)
    knee = sc.setup.patient.joints["knee"]
    assert knee.stiffness_nm_per_rad == ((120.0, 120.0), (80.0, 80.0))
    assert sc.controller_kind == "fixed"
    np.testing.assert_allclose(sc.make_controller().stiffness_nm_per_rad, 30.0)


def test_missing_joint_blocks_fall_back_to_the_preset(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('preset = "severe"\n[patient.knee]\nstiffness_nm_per_rad = [[100, 110], 70]\n')
    sc = load_scenario(path)
    assert sc.setup.patient.joints["hip"].stiffness_nm_per_rad == ((90.0, 120.0), (50.0, 80.0))
    assert sc.setup.patient.joints["knee"].stiffness_nm_per_rad == ((100.0, 110.0), (70.0, 70.0))
    # damping not given for the knee: the preset's stays
    assert sc.setup.patient.joints["knee"].damping_nms_per_rad == ((5.0, 5.0), (5.0, 5.0))


def test_flags_override_the_file(example: Path) -> None:
    sc = load_scenario(
        example,
        {
            "exoskeleton": {"configuration": "full"},
            "controller": {"stiffness_nm_per_rad": 80.0},
            "steps": 5,
            "patient": {"participation": "passive"},
        },
    )
    assert sc.steps == 5
    assert sc.setup.exoskeleton.name == "full"  # the flag replaces the file's per-joint modes
    np.testing.assert_allclose(sc.make_controller().stiffness_nm_per_rad, 80.0)
    assert sc.setup.patient.participation.value == "passive"
    # Changing the kind drops the file's parameters of the old kind.
    assert load_scenario(example, {"controller": {"kind": "transparent"}}).controller_params == {}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[subject]\nmass_kg = -3\n", "subject.mass_kg"),
        ("[subject]\nheight_m = 2.1\n", "1.65-1.90"),
        (
            "[patient.elbow]\nstiffness_nm_per_rad = 3\n",
            "patient.elbow: unknown key; allowed here: participation, passive_damping_nms_per_rad, hip, knee, ankle",
        ),
        ("[patient.knee]\nstiffness_nm_per_rad = [[90, 80], 50]\n", "low must not exceed high"),
        ("[patient.knee]\nstiffness_nm_per_rad = [1, 2, 3]\n", "patient.knee.stiffness_nm_per_rad"),
        ('[controller]\nkind = "pid"\n', "allowed values are transparent, fixed"),
        ("[controller]\nstiffness_nm_per_rad = 9000\n", "controller.stiffness_nm_per_rad"),
        ("[controller]\ngain = 3\n", "controller.gain: not a parameter"),
        ('[exoskeleton]\nknee = "motor"\n', "exoskeleton.knee"),
        ('[exoskeleton]\nconfiguration = "arm"\n', "hip, hip-knee, knee-ankle, ankle, knee, full"),
        (
            '[exoskeleton]\nhip = "absent"\nknee = "passive"\nankle = "absent"\n',
            "at least one joint must be 'active'",
        ),
        ("[gait]\nspeed_kmh = 12\n", "gait.speed_kmh"),
        ('preset = "awful"\n', "healthy, mild, moderate, severe, foot-drop"),
        ('[patient]\nparticipation = "sleepy"\n', "active, passive"),
        ("steps = 0\n", "steps"),
        ("steps = [\n", "not valid TOML"),
    ],
)
def test_bad_values_are_refused_naming_the_field(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert needle in str(info.value)


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.toml")


def test_shipped_scenarios_load() -> None:
    for path in sorted(SCENARIOS.glob("*.toml")):
        assert load_scenario(path).steps >= 1
