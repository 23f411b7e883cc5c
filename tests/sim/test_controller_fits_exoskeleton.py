"""A controller that cannot act on the chosen exoskeleton is refused before anything runs
(issue 16 point 9): in scenario files and in ``exotutor simulate``, naming the joints."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controller.control.base import CONTROLLER_KINDS, check_controller_acts, controller_joints
from controller.errors import ConfigError
from controller.model.exoskeleton import CONFIGURATIONS, Exoskeleton
from controller.sim.scenario import ScenarioError, build_scenario, exoskeleton_of

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


@pytest.mark.parametrize("configuration", list(CONFIGURATIONS))
@pytest.mark.parametrize("kind", list(CONTROLLER_KINDS))
def test_refused_exactly_where_no_joint_it_drives_is_actuated(
    kind: str, configuration: str
) -> None:
    exo = Exoskeleton.named(configuration)
    can_act = bool(set(controller_joints(kind)) & set(exo.active_joints))
    raw = {"exoskeleton": {"configuration": configuration}, "controller": {"kind": kind}}
    if can_act:
        assert build_scenario(raw).controller_kind == kind
        check_controller_acts(kind, exoskeleton_of(raw))
    else:
        with pytest.raises(ScenarioError, match=r"controller\.kind = .*drives only the hip"):
            build_scenario(raw)
        with pytest.raises(ConfigError, match=f"'{configuration}' exoskeleton"):
            check_controller_acts(kind, exoskeleton_of(raw))
    assert can_act or kind == "oscillator"  # only the hip assistance is joint-specific


def test_per_joint_modes_count() -> None:
    raw = {"exoskeleton": {"configuration": "knee", "hip": "active"}}
    check_controller_acts("oscillator", exoskeleton_of(raw))  # the hip is driven now


def test_simulate_refuses_the_oscillator_on_a_knee_exoskeleton() -> None:
    proc = subprocess.run(
        [EXE, "simulate", "--steps", "2", "--controller", "oscillator", "--exoskeleton", "knee"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "oscillator" in proc.stderr and "hip" in proc.stderr
