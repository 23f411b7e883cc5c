"""Suggested assistance (issue 17): an assessment walk, the patient's impedance, settings."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.control.suggest import suggest_from_estimates
from controller.errors import ConfigError
from controller.sim.assessment import assess
from controller.sim.scenario import load_scenario

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def suggested(preset: str, exoskeleton: str = "knee") -> dict:
    setup = load_scenario(
        None, {"preset": preset, "exoskeleton": {"configuration": exoskeleton}, "seed": 1}
    ).setup
    k, b, used = assess(setup)
    return suggest_from_estimates(setup, k, b, used).as_dict()


@pytest.fixture(scope="module")
def full() -> dict[str, dict]:
    return {p: suggested(p, "full") for p in ("mild", "moderate", "severe")}


def test_more_impaired_patient_gets_a_stiffer_suggestion(full: dict[str, dict]) -> None:
    for joint in ("hip", "knee", "ankle"):
        k = {p: full[p]["joints"][joint]["stiffness_nm_per_rad"] for p in full}
        assert k["severe"] > k["moderate"] > k["mild"], (joint, k)
    knee_only = {
        p: suggested(p)["joints"]["knee"]["stiffness_nm_per_rad"] for p in ("mild", "severe")
    }
    assert knee_only["severe"] > knee_only["mild"]


def test_suggestion_says_why_in_the_therapists_terms(full: dict[str, dict]) -> None:
    severe = full["severe"]["joints"]["knee"]["reason"]
    assert severe.startswith("knee stiffness in late swing")
    assert "below the healthy range 70–100: assist" in severe
    mild = full["mild"]["joints"]["hip"]["reason"]
    assert "within or above the healthy range" in mild and "little assistance" in mild
    # The estimate the reason quotes is the patient's, close to what the simulator drew for a
    # severe knee in late swing (seed 002 Table 6: 30-50 N m/rad).
    late_knee = full["severe"]["estimated"]["joints"]["knee"]["stiffness_nm_per_rad"][1]
    assert 30.0 <= late_knee <= 50.0


def test_suggestion_json_has_the_documented_keys(full: dict[str, dict]) -> None:
    out = full["moderate"]
    assert set(out) == {"joints", "alpha", "beta", "estimated"}
    assert set(out["joints"]) == {"hip", "knee", "ankle"}
    for s in out["joints"].values():
        assert set(s) == {"stiffness_nm_per_rad", "damping_nms_per_rad", "reason"}
        assert 0.0 <= s["stiffness_nm_per_rad"] <= 150.0


def test_no_estimate_at_an_actuated_joint_is_refused() -> None:
    setup = load_scenario(None, {}).setup  # the knee actuated
    k = np.full((3, 2), 100.0)
    k[1] = np.nan
    with pytest.raises(ConfigError, match="knee impedance"):
        suggest_from_estimates(setup, k, np.ones((3, 2)), 5)
    with pytest.raises(ConfigError, match=r"suggest\.steps"):
        assess(setup, steps=1)


def test_cli_suggest(tmp_path: Path) -> None:
    proc = subprocess.run(
        [EXE, "suggest", "--preset", "severe", "--seed", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out["joints"]) == {"knee"} and out["alpha"] > 0.0
    scenario = tmp_path / "s.toml"
    scenario.write_text('preset = "mild"\n[exoskeleton]\nconfiguration = "hip-knee"\n')
    proc = subprocess.run(
        [EXE, "suggest", str(scenario), "--json"], capture_output=True, text=True, timeout=300
    )
    assert set(json.loads(proc.stdout)["joints"]) == {"hip", "knee"}
    bad = subprocess.run(
        [EXE, "suggest", "--preset", "weak"], capture_output=True, text=True, timeout=300
    )
    assert bad.returncode == 2 and "preset = 'weak'" in bad.stderr
