"""`exotutor gaitlab` on the real trials of shared/data/holdout (angles only; check only,
nothing is fitted to them) and on a synthetic experiment with EMG, run as a user would.

Physiological ranges (literature, not these trials): peak knee flexion in swing 55-75° at
60-80 % of the cycle, hip range of motion 35-55°, ankle 15-40°.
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

from controller.analysis import CYCLE_PCT, analyse, load_experiment
from controller.cli import build_core_app
from tests.analysis.test_gaitlab import emg_trial, write_experiment
from tests.paths import HOLDOUT, REPO

app = build_core_app()

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))
ROOT = REPO
REFERENCE = HOLDOUT.parent / "reference" / "falisse2019_subject1_gaitcycle_mean_std.csv"
EXAMPLE = ROOT / "scenarios" / "gaitlab" / "holdout.toml"
OPENSIM = HOLDOUT / "opensim_gait10dof18musc_subject01_walk"
FALISSE = HOLDOUT / "falisse2019_subject1_trial_gait_1"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
KNEE_PEAK_DEG = (55.0, 75.0)
SWING_PCT = (60.0, 80.0)


def _leg(file: Path, side: str, condition: str, events: bool) -> dict:
    trial = {
        "file": str(Path(f"{file}_timeseries.csv")),
        "condition": condition,
        "angles": {
            j: f"{j}_{'dorsiflexion' if j == 'ankle' else 'flexion'}_{side}_deg"
            for j in ("hip", "knee", "ankle")
        },
        "side": side,
    }
    if events:
        trial["events_file"] = str(Path(f"{file}_events.csv"))
    return trial


def _physiological(variables: dict) -> None:
    knee, hip, ankle = variables["knee"], variables["hip"], variables["ankle"]
    assert KNEE_PEAK_DEG[0] <= knee["peak"] <= KNEE_PEAK_DEG[1]
    assert SWING_PCT[0] <= knee["peak_pct"] <= SWING_PCT[1]
    assert 35.0 <= hip["rom"] <= 55.0 and 15.0 <= ankle["rom"] <= 40.0


def test_the_example_experiment_runs_as_a_user_would(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        [EXE, "gaitlab", str(EXAMPLE), "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) == {"conditions", "trials", "comparison", "files"}
    falisse, opensim = (
        doc["conditions"]["Falisse 2019, subject 1"],
        doc["conditions"]["OpenSim subject01"],
    )
    assert falisse["strides"] == 11 and opensim["strides"] == 2  # one stride per leg
    for cond in (falisse, opensim):
        assert set(cond) == {"strides", "variables"}
        for var in cond["variables"].values():
            assert set(var) == {"mean", "sd", "peak", "peak_pct", "rom"}
            assert len(var["mean"]) == len(var["sd"]) == 101
        _physiological(cond["variables"])
    assert [t["strides_from"] for t in doc["trials"]] == ["file", "events", "events"]
    knee = doc["comparison"]["variables"]["knee"]
    assert knee["peak_diff"] == pytest.approx(
        opensim["variables"]["knee"]["peak"] - falisse["variables"]["knee"]["peak"], abs=2e-4
    )
    assert set(doc["files"]) == {"angles", "summary", "profiles", "differences"}  # no EMG
    assert (out / "angles.png").read_bytes()[:8] == PNG_MAGIC and not (out / "emg.png").exists()
    with (out / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 and rows[1]["variable"] == "knee"
    assert float(rows[1]["peak"]) == pytest.approx(falisse["variables"]["knee"]["peak"], abs=1e-4)


def test_the_eleven_strides_give_the_published_mean_and_sd(tmp_path: Path) -> None:
    # the reference file is the data providers' mean and SD of the same 11 strides, rounded
    # to 3 decimals: an independent computation of points 0-99 %
    result = analyse(load_experiment(EXAMPLE))
    cond = result.conditions["Falisse 2019, subject 1"]
    with REFERENCE.open() as fh:
        ref = list(csv.DictReader(fh))
    assert [float(r["gait_cycle_pct"]) for r in ref] == list(CYCLE_PCT[:100])
    for var, column in (
        ("hip", "hip_flexion_deg"),
        ("knee", "knee_flexion_deg"),
        ("ankle", "ankle_dorsiflexion_deg"),
    ):
        mean = np.array([float(r[f"{column}_mean"]) for r in ref])
        sd = np.array([float(r[f"{column}_std"]) for r in ref])
        p = cond.profiles[var]
        assert p.mean[:100] == pytest.approx(mean, abs=1e-3)
        assert p.sd[:100] == pytest.approx(sd, abs=1e-3)
    knee = cond.profiles["knee"]
    assert knee.peak == pytest.approx(66.237, abs=1e-3) and knee.peak_pct == 75.0


def test_time_series_trials_from_events_and_from_the_hip_are_physiological(
    tmp_path: Path,
) -> None:
    trials = [
        _leg(OPENSIM, "r", "OpenSim, events", events=True),
        _leg(OPENSIM, "l", "OpenSim, events", events=True),
        _leg(OPENSIM, "r", "OpenSim, hip", events=False),
        _leg(OPENSIM, "l", "OpenSim, hip", events=False),
        _leg(FALISSE, "l", "Falisse trial, hip", events=False),  # its plates saw 1 left step
    ]
    path = write_experiment(tmp_path / "x.toml", trials, discard_strides=0)
    code, output = _invoke("gaitlab", str(path), "--out", str(tmp_path / "out"), "--json")
    assert code == 0, output
    doc = json.loads(output)
    strides = {name: c["strides"] for name, c in doc["conditions"].items()}
    # From the hip, the OpenSim left leg has one more stride than its events file: the heel
    # strike at the first sample (its plate already reads 20.5 N there) is found too.
    assert strides == {"OpenSim, events": 2, "OpenSim, hip": 3, "Falisse trial, hip": 1}
    for cond in doc["conditions"].values():
        _physiological(cond["variables"])
    assert doc["conditions"]["Falisse trial, hip"]["variables"]["knee"]["sd"][0] is None


def _invoke(*args: str) -> tuple[int, str]:
    """The same application in-process: (exit code, stdout + stderr)."""
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


def _flat(text: str) -> str:
    """Text with rich's line wraps undone."""
    return " ".join(text.split())


def test_emg_plots_tables_and_errors_in_process(tmp_path: Path) -> None:
    trials = [
        emg_trial(tmp_path, "without", sigma=0.5, seed=1, strides=12),
        emg_trial(tmp_path, "with", sigma=1.0, seed=2, strides=12),
    ]
    path = write_experiment(
        tmp_path / "x.toml", trials, discard_strides=1, compare=["without", "with"]
    )
    out = tmp_path / "out"
    code, output = _invoke("gaitlab", str(path), "--out", str(out))
    assert code == 0, output
    assert "strides per trial" in output and "B − A: B = with, A = without" in _flat(output)
    for name in ("angles.png", "emg.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    with (out / "profiles.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 2 * 101  # conditions x variables x points
    ta = [float(r["mean"]) for r in rows if r["condition"] == "with" and r["variable"] == "TA"]
    assert 0.0 < max(ta) <= 1.0
    code, output = _invoke("gaitlab", str(tmp_path / "nothing.toml"))
    assert code == 2 and "nothing.toml: cannot be read" in _flat(output)
    path.write_text(path.read_text().replace('"ta_mv"', '"ta_uv"', 1))
    code, output = _invoke("gaitlab", str(path), "--out", str(out))
    assert code == 2 and "no column 'ta_uv'" in _flat(output)
