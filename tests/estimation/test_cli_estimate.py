"""``exotutor estimate`` and the ``estimates`` of ``exotutor simulate --json``, run as a user
would (a real subprocess of the installed script)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from controller.cli import build_core_app
from tests.paths import SCENARIOS

app = build_core_app()

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))
PHASE_KEYS = {"stiffness_true", "stiffness_est", "damping_true", "damping_est"}


def exotutor(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300)


def _short(tmp_path: Path, table: int, steps: int = 4) -> Path:
    """A seed-table scenario cut to a few steps (the command is what is tested here)."""
    text = (SCENARIOS / f"seed-table-{table}.toml").read_text(encoding="utf-8")
    assert "steps = 20\n" in text
    path = tmp_path / f"table-{table}.toml"
    path.write_text(text.replace("steps = 20\n", f"steps = {steps}\n"), encoding="utf-8")
    return path


def test_estimate_json_is_exactly_the_documented_object(tmp_path: Path) -> None:
    proc = exotutor("estimate", str(_short(tmp_path, 4)), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"estimator", "joints", "torque_rms_error_nm"}
    assert out["estimator"] == "augmented"
    # The "knee" exoskeleton: knee active, hip and ankle passive, all present.
    assert set(out["joints"]) == {"hip", "knee", "ankle"} == set(out["torque_rms_error_nm"])
    for phases in out["joints"].values():
        assert set(phases) == {"phase1", "phase2"}
        assert all(set(p) == PHASE_KEYS for p in phases.values())
    ankle = out["joints"]["ankle"]
    assert ankle["phase1"]["stiffness_true"] == 0.0 == ankle["phase2"]["stiffness_true"]
    assert abs(ankle["phase1"]["stiffness_est"]) < 1.0  # foot drop (Table 4)
    knee = out["joints"]["knee"]["phase1"]
    assert knee["stiffness_true"] == 120.0
    assert knee["stiffness_est"] == pytest.approx(120.0, rel=0.1)
    assert 0.0 < out["torque_rms_error_nm"]["knee"] < 10.0


def test_estimator_and_preset_flags(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('steps = 3\nseed = 5\npreset = "mild"\n', encoding="utf-8")
    flags = ("--preset", "severe", "--json")
    obs = json.loads(exotutor("estimate", str(path), "--estimator", "observer", *flags).stdout)
    aug = json.loads(exotutor("estimate", str(path), *flags).stdout)
    assert obs["estimator"] == "observer" and aug["estimator"] == "augmented"
    # The flag beats the file: Table 6's severe knee, 60-80 N m/rad in sub-phase 1.
    knee_true = obs["joints"]["knee"]["phase1"]["stiffness_true"]
    assert 60.0 <= knee_true <= 80.0
    # Same session, same truth; the two estimators differ in their torque error.
    assert aug["joints"]["knee"]["phase1"]["stiffness_true"] == knee_true
    assert obs["torque_rms_error_nm"]["knee"] > aug["torque_rms_error_nm"]["knee"]


def test_human_readable_table_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "torque.png"
    proc = exotutor("estimate", str(_short(tmp_path, 3, steps=2)), "--plot", str(plot))
    assert proc.returncode == 0, proc.stderr
    assert "K error" in proc.stdout and "torque RMS error" in proc.stdout
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_exits_2_and_names_the_field(tmp_path: Path) -> None:
    proc = exotutor("estimate", "--estimator", "telepathy")
    assert proc.returncode == 2
    msg = " ".join(proc.stderr.split())  # rich wraps stderr
    assert "--estimator 'telepathy'" in msg and "observer, kalman, augmented" in msg
    # The other refusals take the same path; checked in-process to spare two start-ups.
    runner = CliRunner()
    for args, expected in (
        (["--plot", str(tmp_path / "torque.bmp")], ".png, .svg, .pdf"),
        ([str(tmp_path / "missing.toml")], "does not exist"),
    ):
        result = runner.invoke(app, ["estimate", *args])
        assert result.exit_code == 2
        assert expected in " ".join(result.output.split())


def test_simulate_json_reports_the_estimates_of_present_joints() -> None:
    proc = exotutor("simulate", "--json", "--steps", "3", "--exoskeleton", "hip-knee")
    assert proc.returncode == 0, proc.stderr
    estimates = json.loads(proc.stdout)["estimates"]
    assert estimates["estimator"] == "augmented"
    assert set(estimates["joints"]) == {"hip", "knee"}  # the ankle is absent
    for phases in estimates["joints"].values():
        for p in phases.values():
            assert set(p) == {"stiffness_est", "damping_est"}
            assert p["stiffness_est"] > 0.0
