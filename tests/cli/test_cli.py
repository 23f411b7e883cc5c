"""The installed ``exotutor`` command, run as a user would (a real subprocess)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def exotutor(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300)


def test_simulate_json_has_the_documented_keys() -> None:
    proc = exotutor("simulate", "--json", "--steps", "12", "--preset", "severe", "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["controller"] == "fixed" and out["preset"] == "severe" and out["steps"] == 12
    assert set(out["metrics"]) == {"e_rms_deg", "tau_user_rms_nm", "tau_robot_rms_nm"}
    assert set(out["per_joint"]) == {"hip", "knee", "ankle"}  # all present in "knee" config
    # The headline metrics are the actuated joint's (only the knee): eq. 7.1.
    assert out["metrics"] == out["per_joint"]["knee"]
    assert out["metrics"]["e_rms_deg"] > 0.0


def test_flags_change_the_run() -> None:
    soft = json.loads(exotutor("simulate", "--json", "--steps", "12", "--stiffness", "10").stdout)
    stiff = json.loads(exotutor("simulate", "--json", "--steps", "12", "--stiffness", "120").stdout)
    assert stiff["metrics"]["e_rms_deg"] < soft["metrics"]["e_rms_deg"]
    hip = json.loads(exotutor("simulate", "--json", "--steps", "3", "--exoskeleton", "hip").stdout)
    assert set(hip["per_joint"]) == {"hip"}


def test_out_writes_npz_and_csv(tmp_path: Path) -> None:
    npz, table = tmp_path / "run.npz", tmp_path / "run.csv"
    assert exotutor("simulate", "--steps", "2", "--out", str(npz)).returncode == 0
    assert exotutor("simulate", "--steps", "2", "--out", str(table)).returncode == 0
    data = np.load(npz)
    for key in (
        "t_s",
        "phase_pct",
        "knee_deg",
        "knee_ref_deg",
        "knee_tau_robot_nm",
        "knee_tau_user_nm",
    ):
        assert key in data
    with table.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(data["t_s"])
    assert float(rows[5]["knee_deg"]) == pytest.approx(float(data["knee_deg"][5]), rel=1e-5)
    # Clinical convention: swing knee flexion is positive and large.
    assert 30.0 < data["knee_ref_deg"].max() < 75.0


def test_bad_input_exits_2_with_a_named_field(tmp_path: Path) -> None:
    proc = exotutor("simulate", "--stiffness", "-4")
    assert proc.returncode == 2
    assert "controller.stiffness_nm_per_rad" in proc.stderr and "0-500" in proc.stderr
    proc = exotutor("simulate", "--out", str(tmp_path / "run.xlsx"))
    assert proc.returncode == 2 and ".npz or .csv" in proc.stderr
    proc = exotutor("simulate", "--participation", "sleepy")
    assert proc.returncode == 2 and "active, passive" in proc.stderr


def test_scenario_file_argument(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('steps = 3\npreset = "mild"\n[controller]\nkind = "transparent"\n')
    out = json.loads(exotutor("simulate", str(path), "--json").stdout)
    assert out["controller"] == "transparent" and out["steps"] == 3 and out["preset"] == "mild"
    assert out["metrics"]["tau_robot_rms_nm"] == 0.0


def test_human_readable_summary() -> None:
    proc = exotutor("simulate", "--steps", "3")
    assert proc.returncode == 0
    assert "E_RMS" in proc.stdout and "real time" in proc.stdout
