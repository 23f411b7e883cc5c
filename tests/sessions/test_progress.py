"""Progress queries against the control core's own metrics of the same runs."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from controller.model.conventions import JOINTS
from controller.sim.metrics import joint_metrics
from controller.system.result import SimulationResult
from sessions.db import Database
from sessions.progress import patient_progress, session_summary, step_series
from sessions.repository import create_patient, create_session, get_patient

from .conftest import SIM_DAMPING, record_run

T0 = datetime(2026, 3, 2, 9, 30, tzinfo=UTC)


def _oracle(result: SimulationResult) -> dict:
    """The core's metrics over every step (``exotutor simulate``'s numbers with last=steps)."""
    return joint_metrics(
        result.q_desired_rad,
        result.q_rad,
        result.tau_user_nm,
        result.tau_robot_nm,
        last=result.steps,
    )


def test_session_means_equal_the_core_metrics(database: Database, sim_runs) -> None:
    result = sim_runs[40.0]
    sid = record_run(database, result)
    with database.session() as db:
        summary = session_summary(db, sid)
        series = step_series(db, sid)
    oracle = _oracle(result)
    assert summary.steps == result.steps and set(summary.joints) == set(JOINTS)
    for i, joint in enumerate(JOINTS):
        m = summary.joints[joint]
        assert m.e_rms_deg == pytest.approx(oracle[joint].e_rms_deg, rel=1e-9)
        assert m.tau_user_rms_nm == pytest.approx(oracle[joint].tau_user_rms_nm, rel=1e-9)
        assert m.tau_robot_rms_nm == pytest.approx(oracle[joint].tau_robot_rms_nm, rel=1e-9)
        k_drawn = result.patient_stiffness_nm_per_rad[:, i, :]
        assert m.patient_stiffness_by_subphase_nm_per_rad == pytest.approx(
            tuple(k_drawn.mean(axis=0))
        )
        np.testing.assert_allclose(series[joint].patient_stiffness_nm_per_rad, k_drawn)
    assert summary.joints["knee"].robot_stiffness_nm_per_rad == pytest.approx(40.0)
    assert summary.joints["knee"].robot_damping_nms_per_rad == pytest.approx(SIM_DAMPING)
    assert summary.joints["hip"].robot_stiffness_nm_per_rad == 0.0  # passive joint


def test_trend_per_week_and_last_against_previous(database: Database, sim_runs) -> None:
    weeks = {10.0: 0.0, 40.0: 1.0, 120.0: 3.0}  # a stiffer robot each time: E_RMS falls
    ids = {
        k: record_run(database, sim_runs[k], started_at=T0 + timedelta(weeks=w))
        for k, w in weeks.items()
    }
    with database.transaction() as db:  # a session without data does not count
        create_session(db, get_patient(db, "P-001"), controller_kind="fixed")
    with database.session() as db:
        progress = patient_progress(db, get_patient(db, "P-001"))
    assert [s.session_id for s in progress.sessions] == [ids[10.0], ids[40.0], ids[120.0]]
    oracle = {k: _oracle(sim_runs[k]) for k in weeks}
    for joint in JOINTS:
        e = [oracle[k][joint].e_rms_deg for k in weeks]
        slope = np.polyfit(list(weeks.values()), e, 1)[0]
        assert progress.trend_per_week[joint]["e_rms_deg"] == pytest.approx(slope, rel=1e-9)
        change = progress.last_vs_previous[joint]["e_rms_deg"]
        assert change.last == pytest.approx(e[2]) and change.previous == pytest.approx(e[1])
        assert change.change == pytest.approx(e[2] - e[1])
    knee_k = progress.trend_per_week["knee"]["robot_stiffness_nm_per_rad"]
    assert knee_k == pytest.approx(np.polyfit([0, 1, 3], [10.0, 40.0, 120.0], 1)[0])
    assert progress.trend_per_week["knee"]["e_rms_deg"] < 0.0
    assert progress.last_vs_previous["knee"]["tau_robot_rms_nm"].change > 0.0
    assert progress.as_dict()["last_vs_previous"]["previous_session_id"] == ids[40.0]


def test_a_single_session_has_no_trend_and_no_comparison(database: Database, sim_runs) -> None:
    record_run(database, sim_runs[10.0], started_at=T0)
    with database.transaction() as db:
        create_patient(db, "P-EMPTY")
    with database.session() as db:
        one = patient_progress(db, get_patient(db, "P-001"))
        none = patient_progress(db, get_patient(db, "P-EMPTY"))
    assert len(one.sessions) == 1 and one.last_vs_previous == {}
    assert all(v is None for joint in one.trend_per_week.values() for v in joint.values())
    assert none.sessions == [] and none.trend_per_week == {}


def test_progress_and_compare_give_one_figure_per_session(database: Database, sim_runs) -> None:
    """The Progress view (patient_progress) and Compare/the summary (clinical_summary) read a
    session's tracking error and effort from one function: the same numbers, to the last bit,
    and both the core's (``exotutor simulate``'s) per-step means."""
    from sessions.outcomes import clinical_summary

    ids = [
        record_run(database, sim_runs[k], started_at=T0 + timedelta(days=d))
        for d, k in enumerate((10.0, 120.0))
    ]
    with database.session() as db:
        progress = patient_progress(db, get_patient(db, "P-001")).as_dict()
        compared = [clinical_summary(db, sid)["outcome"] for sid in ids]
    by_id = {s["session_id"]: s for s in progress["sessions"]}
    for outcome, k in zip(compared, (10.0, 120.0), strict=True):
        shown = by_id[outcome["session_id"]]
        oracle = _oracle(sim_runs[k])
        for joint, figures in outcome["joints"].items():
            assert shown["joints"][joint]["e_rms_deg"] == figures["e_rms_deg"]
            assert figures["e_rms_deg"] == pytest.approx(oracle[joint].e_rms_deg, rel=1e-9)
            if figures["effort_pct"] is not None:
                assert shown["joints"][joint]["effort_pct"] == figures["effort_pct"]
        assert shown["controller_name"] == outcome["controller_name"] == "fixed support"
