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


def suggested(preset: str, exoskeleton: str = "knee", seed: int = 1) -> dict:
    setup = load_scenario(
        None, {"preset": preset, "exoskeleton": {"configuration": exoskeleton}, "seed": seed}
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
    assert severe.startswith("Knee stiffness ") and " in early swing, " in severe
    assert "below the range of mild impairment (100 / 70 N·m/rad)" in severe
    assert "healthy" not in severe and "assist" not in severe
    k = full["severe"]["joints"]["knee"]["stiffness_nm_per_rad"]
    assert f"suggested {k:.0f} N·m/rad, {100 * k / 150:.0f} % of the ceiling" in severe
    mild = full["mild"]["joints"]["hip"]["reason"]
    assert "in the range of mild impairment or better" in mild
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


def test_suggestions_separate_the_presets_by_more_than_the_seeds_spread() -> None:
    """Knee, seeds 1-3: each preset's suggested stiffness is apart from the next one's by more
    than twice the spread (half the range) of the suggestion over the seeds, which is the
    estimator's (patient drawn per step, estimated from 8 steps); the reason names both
    sub-phases whatever the seed."""
    knee: dict[str, list[float]] = {}
    reasons: dict[str, set[str]] = {}
    for preset in ("mild", "moderate", "severe"):
        for seed in (1, 2, 3):
            joint = suggested(preset, seed=seed)["joints"]["knee"]
            knee.setdefault(preset, []).append(joint["stiffness_nm_per_rad"])
            reasons.setdefault(preset, set()).add(joint["reason"].split(":")[1].split(";")[0])
    spread = max(float(np.ptp(v)) / 2.0 for v in knee.values())
    means = [float(np.mean(knee[p])) for p in ("mild", "moderate", "severe")]
    assert means[1] - means[0] > max(2.0 * spread, 2.0)
    assert means[2] - means[1] > max(2.0 * spread, 2.0)
    assert all(len(r) == 1 for r in reasons.values())  # the same verdict on every seed
