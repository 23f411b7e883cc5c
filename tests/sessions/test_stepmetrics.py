"""Step metrics of a live loop's frames: ticks without a measurement are left out."""

from __future__ import annotations

import numpy as np

from controller.runtime.telemetry import PACKED_COLUMNS, frames_from_result
from sessions.db import Database
from sessions.recorder import Recorder
from sessions.repository import create_patient, create_session, step_metrics, transition
from sessions.stepmetrics import metrics_from_packed

_COL = {name: i for i, name in enumerate(PACKED_COLUMNS)}
_MEASURED = [
    _COL[f"{f}[{j}]"]
    for f in ("q_rad", "qd_rad_s", "tau_robot_nm")
    for j in ("hip", "knee", "ankle")
]


def _step_rows(sim_runs, step: int = 2) -> np.ndarray:
    result = sim_runs[40.0]
    rows = np.stack([f.pack() for f in frames_from_result(result)])
    return rows[rows[:, _COL["step"]] == step].copy()


def test_a_missing_measurement_is_left_out_of_the_rms(sim_runs) -> None:
    rows = _step_rows(sim_runs)
    full = {(m["subphase"], m["joint"]): m for m in metrics_from_packed(rows)}
    missing = rows.copy()
    lost = [5, 6, 40]  # three ticks whose measurement did not arrive
    missing[np.ix_(lost, _MEASURED)] = np.nan
    kept = np.setdiff1d(np.arange(len(rows)), lost)
    got = {(m["subphase"], m["joint"]): m for m in metrics_from_packed(missing)}
    expected = {(m["subphase"], m["joint"]): m for m in metrics_from_packed(rows[kept])}
    assert got.keys() == full.keys()
    for key, m in got.items():
        assert np.isfinite(m["e_rms_deg"]) and np.isfinite(m["tau_robot_rms_nm"])
        assert m["samples"] == expected[key]["samples"]
        assert m["e_rms_deg"] == expected[key]["e_rms_deg"]
    per_subphase = {s: got[(s, "knee")]["samples"] for s in (1, 2)}
    assert sum(per_subphase.values()) == len(rows) - len(lost)


def test_a_subphase_without_any_measurement_has_no_row_and_an_estimate_gap_is_skipped(
    sim_runs,
) -> None:
    rows = _step_rows(sim_runs)
    sub2 = rows[:, _COL["subphase"]] == 2
    rows[np.ix_(np.flatnonzero(sub2), _MEASURED)] = np.nan
    tau_user = [_COL[f"tau_user_estimate_nm[{j}]"] for j in ("hip", "knee", "ankle")]
    rows[:, tau_user] = 1.5
    rows[0, tau_user] = np.nan  # the estimator's first tick of a step
    metrics = metrics_from_packed(rows)
    assert {m["subphase"] for m in metrics} == {1}
    assert all(abs(m["tau_user_rms_nm"] - 1.5) < 1e-6 for m in metrics)


def test_the_recorder_stores_a_step_with_missing_ticks(database: Database, sim_runs) -> None:
    with database.transaction() as db:
        sid = create_session(db, create_patient(db, "P-GAP"), controller_kind="fixed").id
        transition(db, sid, "running")
    rows = np.concatenate([_step_rows(sim_runs, 0), _step_rows(sim_runs, 1)])
    rows[np.ix_([3, 4], _MEASURED)] = np.nan
    with Recorder(database, sid, capacity_frames=len(rows)) as rec:
        for row in rows:
            assert rec.submit_packed(row)
    assert rec.stats.recorded == len(rows) and rec.stats.failed_commits == 0
    with database.session() as db:
        stored = step_metrics(db, sid)
    assert {m.step for m in stored} == {0, 1}
    assert all(np.isfinite(m.e_rms_deg) for m in stored)
