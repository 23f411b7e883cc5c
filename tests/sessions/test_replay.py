"""What-if replay (``exotutor replay``): a recorded session re-simulated with its patient's
impedance step by step, under the recorded or other settings."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.sim.scenario import load_scenario
from controller.sim.simulator import Simulator
from sessions.db import DATABASE_URL_ENV, Database
from sessions.errors import NotFoundError, StoreConfigError
from sessions.replay import plan_replay, run_replay, simulate_plan
from sessions.repository import create_patient, create_session, transition
from sessions.simulation import create_simulated_session, record_simulation

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def exotutor(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, DATABASE_URL_ENV: url}
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=300, env=env)


def simulated_session(database: Database, code: str, **overrides: object) -> int:
    """What ``exotutor sessions simulate`` stores: a completed simulated session."""
    sc = load_scenario(None, {"steps": 8, "seed": 3, "preset": "severe", **overrides})
    controller = sc.make_controller()
    result = Simulator(sc.setup, controller).run(sc.steps)
    with database.transaction() as db:
        session = create_simulated_session(db, create_patient(db, code), sc)
        transition(db, session.id, "running")
        record_simulation(
            db,
            session.id,
            result,
            robot_damping_nms_per_rad=getattr(controller, "damping_nms_per_rad", None),
        )
        transition(db, session.id, "completed")
        return session.id


def test_a_replay_under_the_recorded_settings_predicts_the_recorded_metrics(
    database: Database,
) -> None:
    sid = simulated_session(database, "P-R1", controller={"kind": "mpc"})
    with database.session() as db:
        plan = plan_replay(db, sid)
    out = run_replay(plan)
    assert out["controller"] == out["recorded"]["controller"] == "mpc"
    assert out["steps"] == 8 and plan.filled == 0
    for key in ("e_rms_deg", "tau_user_rms_nm", "tau_robot_rms_nm"):
        assert out["predicted"]["metrics"][key] == pytest.approx(
            out["recorded"]["metrics"][key], rel=1e-9
        ), key
        assert abs(out["change"][key]) < 1e-9
    assert out["predicted"]["robot_stiffness_mean_nm_per_rad"]["knee"] == pytest.approx(
        out["recorded"]["robot_stiffness_mean_nm_per_rad"]["knee"], rel=1e-9
    )


def test_the_replayed_patient_is_the_recorded_one_step_by_step(database: Database) -> None:
    sid = simulated_session(database, "P-R2")
    with database.session() as db:
        plan = plan_replay(db, sid, controller="transparent")
    result = simulate_plan(plan)
    np.testing.assert_array_equal(result.patient_stiffness_nm_per_rad, plan.stiffness_nm_per_rad)
    np.testing.assert_array_equal(result.patient_damping_nms_per_rad, plan.damping_nms_per_rad)
    # severe preset, drawn per step: the steps differ from one another
    assert np.ptp(plan.stiffness_nm_per_rad[:, 1, 0]) > 1.0


def test_other_weights_and_another_controller_change_the_prediction(database: Database) -> None:
    sid = simulated_session(database, "P-R3", controller={"kind": "mpc"})
    with database.session() as db:
        costly = run_replay(plan_replay(db, sid, alpha=1.5e4, beta=50.0))
        none = run_replay(plan_replay(db, sid, controller="transparent"))
        fixed = run_replay(plan_replay(db, sid, controller="fixed"))
    rec = costly["recorded"]["metrics"]
    # torque made 50x dearer: less robot torque, worse tracking
    assert costly["predicted"]["metrics"]["tau_robot_rms_nm"] < rec["tau_robot_rms_nm"]
    assert costly["predicted"]["metrics"]["e_rms_deg"] > rec["e_rms_deg"]
    assert costly["beta"] == 50.0 and costly["alpha"] == 1.5e4
    assert none["predicted"]["metrics"]["tau_robot_rms_nm"] == pytest.approx(0.0, abs=1e-12)
    assert none["predicted"]["metrics"]["e_rms_deg"] > rec["e_rms_deg"]
    assert fixed["controller"] == "fixed" and fixed["alpha"] is None  # no weights
    json.dumps(costly)


def test_bad_replays_are_refused_before_anything_runs(database: Database) -> None:
    sid = simulated_session(database, "P-R4")  # fixed impedance
    with database.session() as db:
        with pytest.raises(ConfigError, match="alpha, beta: controller 'fixed' has no cost"):
            plan_replay(db, sid, alpha=1e4)
        with pytest.raises(
            ConfigError, match=r"controller\.beta = -1.0: allowed range is 0-1e\+09"
        ):
            plan_replay(db, sid, controller="mpc", beta=-1.0)
        with pytest.raises(ConfigError, match=r"controller\.kind = 'pid': allowed values are"):
            plan_replay(db, sid, controller="pid")
        with pytest.raises(NotFoundError):
            plan_replay(db, 999)
    with database.transaction() as db:
        empty = create_session(db, create_patient(db, "P-R5"), controller_kind="fixed").id
    with database.session() as db, pytest.raises(StoreConfigError, match="no step metrics"):
        plan_replay(db, empty)


def test_the_command_prints_json_draws_the_plot_and_refuses_bad_input(
    database: Database, db_url: str, tmp_path: Path
) -> None:
    sid = simulated_session(database, "P-R6", controller={"kind": "mpc"})
    plot = tmp_path / "replay.png"
    proc = exotutor(
        db_url,
        "replay",
        str(sid),
        "--alpha",
        "20000",
        "--beta",
        "0.5",
        "--json",
        "--plot",
        str(plot),
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["alpha"] == 20000.0 and out["beta"] == 0.5 and out["session_id"] == sid
    assert set(out["predicted"]["metrics"]) == set(out["recorded"]["metrics"])
    assert plot.read_bytes().startswith(b"\x89PNG")
    proc = exotutor(db_url, "replay", str(sid))
    assert proc.returncode == 0 and "E_RMS (deg)" in proc.stdout and "recorded" in proc.stdout
    proc = exotutor(db_url, "replay", str(sid), "--controller", "fixed", "--alpha", "1")
    assert proc.returncode == 2 and "has no cost weights" in proc.stderr
    proc = exotutor(db_url, "replay", "999")
    assert proc.returncode == 2 and "999" in proc.stderr
