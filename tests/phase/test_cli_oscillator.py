"""`exotutor oscillator`, `hip-assist` and `phase`, run as a user would (real subprocesses).

Each command runs once as a real subprocess of the installed script; variations of flags and
error paths run in-process through Typer's runner on the same application (start-up of the
installed script costs about 1.5 s, the work itself well under a second).
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from controller.cli import build_core_app
from controller.phase.oscillator import design
from tests.paths import HOLDOUT

app = build_core_app()

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))
OPENSIM = HOLDOUT / "opensim_gait10dof18musc_subject01_walk_timeseries.csv"
ELEVEN = HOLDOUT / "falisse2019_subject1_all_11_strides.csv"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def exotutor(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300)


def _json(*args: str) -> dict:
    proc = exotutor(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _invoke(*args: str) -> tuple[int, str]:
    """The same application in-process: (exit code, stdout + stderr)."""
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


def _json_in_process(*args: str) -> dict:
    code, output = _invoke(*args, "--json")
    assert code == 0, output
    return json.loads(output)


def test_oscillator_json_has_exactly_the_documented_keys_and_reaches_the_target(
    tmp_path: Path,
) -> None:
    plot = tmp_path / "validation.png"
    out = _json(
        "oscillator", "--amplitude", "1", "--omega", "5", "--duration", "40", "--plot", str(plot)
    )
    assert set(out) == {
        "c",
        "d",
        "predicted_omega",
        "measured",
        "after_switch",
        "radial_spread_rad",
    }
    assert set(out["measured"]) == {"amplitude_rad", "omega_rad_s"}
    c, d = design(1.0, 5.0)
    assert out["c"] == pytest.approx(c) and out["d"] == pytest.approx(d)
    assert out["predicted_omega"] == pytest.approx(5.0)
    assert out["measured"]["amplitude_rad"] == pytest.approx(1.0, rel=0.005)
    assert out["measured"]["omega_rad_s"] == pytest.approx(5.0, rel=0.005)
    assert out["after_switch"] is None
    assert out["radial_spread_rad"] < 5e-3  # still settling from rest: 0.0012 rad at 20-40 s
    assert plot.read_bytes()[:8] == PNG_MAGIC


def test_oscillator_switch_gain_noise_and_redesign() -> None:
    out = _json_in_process(
        "oscillator",
        "--amplitude",
        "1",
        "--omega",
        "6",
        "--then-omega",
        "5",
        "--switch-at",
        "30",
        "--duration",
        "60",
        "--gain",
        "0.465",
    )
    assert out["c"] == pytest.approx(design(1.0, 6.0)[0] / 0.465)  # commands c/G
    after = out["after_switch"]
    assert set(after) == {"amplitude_rad", "omega_rad_s", "settling_s"}
    assert after["amplitude_rad"] == pytest.approx(1.0, rel=0.005)
    assert after["omega_rad_s"] == pytest.approx(5.0, rel=0.005)
    assert 0.0 < after["settling_s"] < 30.0
    noisy = (
        "oscillator",
        "--amplitude",
        "0.56",
        "--omega",
        "5",
        "--duration",
        "60",
        "--noise",
        "1.5",
    )
    plain = _json_in_process(*noisy)
    robust = _json_in_process(*noisy, "--redesign-eta", "4.5")
    assert robust["radial_spread_rad"] <= 0.5 * plain["radial_spread_rad"]


def test_hip_assist_json_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "hip.png"
    out = _json("hip-assist", "--plot", str(plot))
    assert set(out) == {"without", "with"}
    for key in out:
        assert set(out[key]) == {"peak_nm", "rms_nm"}
    assert out["with"]["peak_nm"] < out["without"]["peak_nm"]
    assert out["with"]["rms_nm"] < out["without"]["rms_nm"]
    assert plot.read_bytes()[:8] == PNG_MAGIC
    none = _json_in_process("hip-assist", "--c-a", "0", "--d-a", "0")
    assert none["with"] == none["without"]


def test_phase_reads_a_holdout_trial(tmp_path: Path) -> None:
    plot = tmp_path / "phase.png"
    out = _json("phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--plot", str(plot))
    assert set(out) == {"heel_strikes_s", "cadence_steps_per_min", "phase_pct", "calibration"}
    assert out["calibration"] == "falisse2019+dorschky2019+opensim-normal-gait"
    with OPENSIM.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(out["phase_pct"]) == len(rows)
    assert all(0.0 <= p < 100.0 for p in out["phase_pct"])
    # Force plates: right heel strikes at 0.6183 and 1.8533 s, stride 1.235 s. Offline (the
    # default) both within 5 % (measured −2.7 and −2.1 %).
    assert len(out["heel_strikes_s"]) == 2
    for detected, plate in zip(out["heel_strikes_s"], (0.6183, 1.8533), strict=True):
        assert abs(detected - plate) < 0.05 * 1.235
    assert out["cadence_steps_per_min"] == pytest.approx(120.0 / 1.235, rel=0.05)
    assert plot.read_bytes()[:8] == PNG_MAGIC
    code, text = _invoke("phase", str(OPENSIM), "--angle-column", "hip_flexion_l_deg")
    assert code == 0 and "heel strikes (s, portrait, offline)" in text
    # Live, the causal estimator as the controller runs it: the first within 10 % (−6.0 %).
    live = _json_in_process(
        "phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--mode", "live"
    )
    assert len(live["heel_strikes_s"]) == 2
    assert abs(live["heel_strikes_s"][0] - 0.6183) < 0.1 * 1.235
    assert live["heel_strikes_s"] != out["heel_strikes_s"]
    afo = _json_in_process(
        "phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--estimator", "afo"
    )
    for detected, plate in zip(afo["heel_strikes_s"], (0.6183, 1.8533), strict=True):
        assert abs(detected - plate) < 0.05 * 1.235  # measured +0.3 and +0.2 %
    # One subject's calibration instead of the population: Falisse's curve alone (−3.1, −3.6).
    falisse = _json_in_process(
        "phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--calibration", "falisse2019"
    )
    assert falisse["calibration"] == "falisse2019"
    assert falisse["heel_strikes_s"] != out["heel_strikes_s"]
    for detected, plate in zip(falisse["heel_strikes_s"], (0.6183, 1.8533), strict=True):
        assert abs(detected - plate) < 0.05 * 1.235


def test_phase_reads_the_time_normalised_strides(tmp_path: Path) -> None:
    """The 11 Falisse strides (100 rows each, no time column) laid end to end at 1.11 s: all
    11 heel strikes, each within 5 % of its stride's first row (measured −1.6…+4.2 %); rows
    at 100/1.11 Hz give the same times."""
    plot = tmp_path / "strides.png"
    args = ("phase", str(ELEVEN), "--angle-column", "hip_flexion_deg")
    out = _json_in_process(*args, "--stride-time", "1.11", "--plot", str(plot))
    assert len(out["phase_pct"]) == 1100
    starts = 1.11 * np.arange(11)
    assert len(out["heel_strikes_s"]) == 11
    assert np.max(np.abs(np.array(out["heel_strikes_s"]) - starts)) < 0.05 * 1.11
    assert out["cadence_steps_per_min"] == pytest.approx(120.0 / 1.11, rel=0.02)
    assert plot.read_bytes()[:8] == PNG_MAGIC
    by_rate = _json_in_process(*args, "--sample-rate", str(100.0 / 1.11))
    assert by_rate["heel_strikes_s"] == pytest.approx(out["heel_strikes_s"], abs=1e-3)
    code, output = _invoke(*args)
    words = " ".join(output.split())  # the error console wraps long lines
    assert code == 2 and "no column 'time_s'" in words and "give their stride time" in words


def test_bad_input_exits_2_naming_the_field(tmp_path: Path) -> None:
    proc = exotutor("oscillator", "--amplitude", "-1", "--omega", "5")
    assert (
        proc.returncode == 2 and "amplitude_rad" in proc.stderr and "allowed range" in proc.stderr
    )
    code, output = _invoke("phase", str(OPENSIM), "--angle-column", "hip_deg")
    assert code == 2 and "no column 'hip_deg'" in output
    assert "hip_flexion_r_deg" in output  # the columns the file has
    code, output = _invoke(
        "phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--calibration", "winter"
    )
    words = " ".join(output.split())
    assert code == 2 and "--calibration 'winter'" in words and "opensim-normal-gait" in words
    for args, needle in (
        (
            (
                "oscillator",
                "--amplitude",
                "1",
                "--omega",
                "5",
                "--switch-at",
                "90",
                "--duration",
                "60",
            ),
            "switch_at_s",
        ),
        (("oscillator", "--amplitude", "1", "--omega", "5", "--noise", "-2"), "noise"),
        (("hip-assist", "--plot", str(tmp_path / "hip.jpg")), ".png"),
        (("hip-assist", "--d-a", "1e4"), "d_a_nm"),
        (("phase", str(tmp_path / "missing.csv"), "--angle-column", "hip"), "cannot be read"),
        (("phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--mode", "x"), "live"),
        (
            ("phase", str(OPENSIM), "--angle-column", "hip_flexion_r_deg", "--estimator", "kf"),
            "afo",
        ),
        (
            (
                "phase",
                str(ELEVEN),
                "--angle-column",
                "hip_flexion_deg",
                "--stride-time",
                "1.11",
                "--sample-rate",
                "90",
            ),
            "give one of them",
        ),
    ):
        code, output = _invoke(*args)
        assert code == 2 and needle in output, args
