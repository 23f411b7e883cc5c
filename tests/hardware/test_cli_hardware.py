"""``exotutor can-check``, ``exotutor bench loop`` and ``simulate --plant``, as a user runs them."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def exotutor(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300)


def test_can_check_commissions_the_emulated_drive() -> None:
    channel = f"cli-{uuid.uuid4().hex[:8]}"
    proc = exotutor(
        "can-check",
        "--interface",
        "virtual",
        "--channel",
        channel,
        "--node-id",
        "5",
        "--emulate",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"device_name", "modes", "rated_torque_nm", "state_reached"} <= set(out)
    assert out["device_name"] == "EPOS4" and out["node_id"] == 5
    assert "CYCLIC SYNCHRONOUS TORQUE" in out["modes"]
    assert out["rated_torque_nm"] == pytest.approx(0.512871)
    assert out["state_reached"] == "OPERATION ENABLED"
    assert out["state_after"] == "SWITCH ON DISABLED"
    bad = exotutor("can-check", "--emulate", "--bitrate", "250000", "--channel", channel)
    assert bad.returncode == 2 and "can.bitrate" in bad.stderr and "500000" in bad.stderr


def test_bench_loop_prints_the_timing_keys() -> None:
    proc = exotutor(
        "bench", "loop", "--plant", "sim", "--rate", "200", "--duration", "0.5", "--json"
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"rate_hz", "lateness_p50_us", "lateness_p99_us", "misses", "ticks"} <= set(out)
    assert out["rate_hz"] == 200.0 and out["ticks"] == 100
    assert out["lateness_p50_us"] <= out["lateness_p99_us"]


def test_simulate_on_the_can_emulator_gives_the_same_json() -> None:
    args = ("simulate", "--json", "--steps", "3", "--seed", "5", "--stiffness", "40")
    sim = json.loads(exotutor(*args).stdout)
    proc = exotutor(*args, "--plant", "can-emulator")
    assert proc.returncode == 0, proc.stderr
    can = json.loads(proc.stdout)
    assert set(can) == set(sim) and set(can["per_joint"]) == set(sim["per_joint"])
    # The same session, up to the drive's quantisation (see test_equivalence).
    assert can["metrics"]["e_rms_deg"] == pytest.approx(sim["metrics"]["e_rms_deg"], abs=0.01)
    assert can["metrics"]["tau_robot_rms_nm"] == pytest.approx(
        sim["metrics"]["tau_robot_rms_nm"], abs=0.03
    )
