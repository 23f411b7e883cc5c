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
    # The machine's floor, measured in the same run with the same pacer, beside the loop.
    assert {"floor_misses", "floor_p99_us", "floor_ticks"} <= set(out)
    assert out["floor_ticks"] == out["ticks"] and out["floor_misses"] >= 0


def test_bench_loop_counts_the_misses_near_each_kind_of_live_change() -> None:
    proc = exotutor(
        "bench", "loop", "--plant", "sim", "--duration", "3", "--changes", "1", "--json"
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["controller"] == "mpc"  # changes are made on an MPC session, as in the clinic
    assert out["changes"] == {"weights": 1, "parameters": 1, "estimator": 1, "replacement": 2}
    assert out["changes_refused"] == 0
    assert set(out["misses_near_changes_by_kind"]) == set(out["changes"])
    assert 0 <= out["misses_near_changes"] <= out["misses"]
    assert out["ticks_near_changes"] >= 5 * 20  # 100 ms after each of the five, at 200 Hz
    assert out["floor_expected_near_changes"] >= 0.0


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
