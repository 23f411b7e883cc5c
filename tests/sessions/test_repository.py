"""Users, patients, sessions and their records: values checked, audit trails kept."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select

from controller.control.base import FixedImpedance
from controller.errors import ConfigError
from sessions.db import Database
from sessions.errors import ConfirmationError, NotFoundError, SessionClosedError, StoreConfigError
from sessions.models import ParameterChange, StepMetric, TelemetryChunk, TherapySession
from sessions.passwords import verify_password
from sessions.repository import (
    add_safety_event,
    audit_log,
    change_parameter,
    create_patient,
    create_session,
    create_user,
    delete_patient,
    get_patient,
    get_session,
    get_user,
    transition,
)

from .conftest import record_run


def test_users_store_a_salted_hash_and_refuse_bad_values(database: Database) -> None:
    with database.transaction() as db:
        user = create_user(db, "anna.t", "therapist", "correct horse")
        assert user.password_hash != "correct horse"
        assert verify_password("correct horse", user.password_hash)
        assert not verify_password("wrong horse!", user.password_hash)
        other = create_user(db, "ben", "researcher", "correct horse")
        assert other.password_hash != user.password_hash  # salted
    with (
        pytest.raises(
            StoreConfigError, match=r"user\.role = 'nurse'.*therapist, researcher, admin"
        ),
        database.transaction() as db,
    ):
        create_user(db, "carl", "nurse", "long enough")
    with pytest.raises(StoreConfigError, match="at least 8"), database.transaction() as db:
        create_user(db, "dora", "admin", "short")
    with pytest.raises(StoreConfigError, match="already taken"), database.transaction() as db:
        create_user(db, "anna.t", "admin", "long enough")
    with database.session() as db:
        assert get_user(db, "anna.t").role == "therapist"
        with pytest.raises(NotFoundError, match="'carl'"):
            get_user(db, "carl")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"code": "Anna Rossi"}, "patient.code"),
        ({"birth_year": 1850}, "patient.birth_year = 1850: allowed range is 1900-"),
        ({"affected_side": "up"}, "patient.affected_side = 'up': allowed values are left"),
        ({"height_m": 3.1}, "patient.height_m = 3.1: allowed range is 0.5-2.5 m"),
        ({"mass_kg": 5.0}, "patient.mass_kg = 5.0: allowed range is 10-300 kg"),
    ],
)
def test_patient_values_are_checked(database: Database, kwargs: dict, field: str) -> None:
    args = {"code": "P-1", **kwargs}
    code = args.pop("code")
    with (
        pytest.raises(StoreConfigError, match=field.replace(".", r"\.")),
        database.transaction() as db,
    ):
        create_patient(db, code, **args)
    with database.session() as db:
        assert db.scalar(select(func.count()).select_from(TherapySession)) == 0


def test_sessions_refuse_what_the_controller_refuses(database: Database) -> None:
    with database.transaction() as db:
        patient = create_patient(db, "P-2")
    with (
        pytest.raises(ConfigError, match=r"controller\.stiffness_nm_per_rad"),
        database.transaction() as db,
    ):
        create_session(
            db, patient, controller_kind="fixed", controller_params={"stiffness_nm_per_rad": -3}
        )
    with (
        pytest.raises(ConfigError, match=r"controller\.kind = 'magic'"),
        database.transaction() as db,
    ):
        create_session(db, patient, controller_kind="magic")
    with (
        pytest.raises(StoreConfigError, match=r"session\.plant = 'usb'"),
        database.transaction() as db,
    ):
        create_session(db, patient, controller_kind="fixed", plant="usb")
    with database.transaction() as db:
        s = create_session(
            db, patient, controller_kind="fixed", exoskeleton_configuration="hip-knee"
        )
        assert s.state == "created" and s.software_version
        # The parameters it runs with are stored, defaults included.
        default = FixedImpedance()
        assert s.controller_params == {
            "stiffness_nm_per_rad": float(default.stiffness_nm_per_rad[0]),
            "damping_nms_per_rad": float(default.damping_nms_per_rad[0]),
            "damping_on": default.damping_on,  # the fixed support keeps seed 002's law
        }


def test_parameter_changes_are_an_audit_trail(database: Database) -> None:
    with database.transaction() as db:
        therapist = create_user(db, "anna", "therapist", "long enough")
        patient = create_patient(db, "P-3")
        sid = create_session(
            db, patient, controller_kind="fixed", controller_params={"stiffness_nm_per_rad": 30.0}
        ).id
        transition(db, sid, "running")
        change_parameter(
            db, sid, "stiffness_nm_per_rad", 45.0, user=therapist, reason="knee buckling", t_s=12.5
        )
        change_parameter(db, sid, "damping_nms_per_rad", 3.0, user=therapist, reason="oscillation")
    # A value the controller refuses changes nothing.
    with pytest.raises(ConfigError, match="0-500"), database.transaction() as db:
        change_parameter(db, sid, "stiffness_nm_per_rad", 900.0, reason="typo")
    with pytest.raises(ConfigError, match="not a parameter"), database.transaction() as db:
        change_parameter(db, sid, "gain", 1.0)
    with database.transaction() as db:
        s = get_session(db, sid)
        assert s.controller_params == {
            "stiffness_nm_per_rad": 45.0,
            "damping_nms_per_rad": 3.0,
            "damping_on": "velocity",
        }
        trail = [
            (c.parameter, c.old_value, c.new_value, c.reason, c.user.username)
            for c in s.parameter_changes
        ]
        assert trail == [
            ("stiffness_nm_per_rad", 30.0, 45.0, "knee buckling", "anna"),
            ("damping_nms_per_rad", 2.0, 3.0, "oscillation", "anna"),  # the default it ran with
        ]
        assert s.parameter_changes[0].t_s == 12.5 and s.parameter_changes[0].changed_at.tzinfo
        transition(db, sid, "completed")
    with pytest.raises(SessionClosedError, match="completed"), database.transaction() as db:
        change_parameter(db, sid, "stiffness_nm_per_rad", 50.0)


def test_safety_events_are_checked_and_kept(database: Database) -> None:
    with database.transaction() as db:
        sid = create_session(db, create_patient(db, "P-4"), controller_kind="transparent").id
        add_safety_event(
            db, sid, "torque_limit", 3.25, joint="knee", value=61.0, limit=60.0, message="clipped"
        )
    with (
        pytest.raises(StoreConfigError, match=r"safety_event\.joint = 'elbow'"),
        database.transaction() as db,
    ):
        add_safety_event(db, sid, "torque_limit", 1.0, joint="elbow")
    with pytest.raises(NotFoundError, match="session 999"), database.transaction() as db:
        add_safety_event(db, 999, "estop", 1.0)
    with database.session() as db:
        (event,) = get_session(db, sid).safety_events
        assert (event.kind, event.joint, event.value, event.limit) == (
            "torque_limit",
            "knee",
            61.0,
            60.0,
        )


def _count(database: Database, model: type, sid: int) -> int:
    with database.session() as db:
        return int(
            db.scalar(select(func.count()).select_from(model).where(model.session_id == sid))
        )


def test_deleting_a_patient_needs_confirmation_and_leaves_an_audit_record(
    database: Database, sim_runs: dict
) -> None:
    sid = record_run(database, sim_runs[40.0], patient_code="P-DEL")
    with database.transaction() as db:
        change_parameter_sid = create_session(
            db, get_patient(db, "P-DEL"), controller_kind="fixed"
        ).id
        transition(db, change_parameter_sid, "running")
        change_parameter(db, change_parameter_sid, "stiffness_nm_per_rad", 20.0)
    frames = _count(database, TelemetryChunk, sid)
    assert frames > 0 and _count(database, StepMetric, sid) > 0
    for wrong in ("", "P-DE", "p-del"):
        with pytest.raises(ConfirmationError, match="confirm"), database.transaction() as db:
            delete_patient(db, "P-DEL", confirm=wrong, actor="anna")
    assert _count(database, TelemetryChunk, sid) == frames  # nothing was deleted
    with database.transaction() as db:
        record = delete_patient(db, "P-DEL", confirm="P-DEL", actor="anna")
    with database.session() as db:
        with pytest.raises(NotFoundError):
            get_patient(db, "P-DEL")
        with pytest.raises(NotFoundError):
            get_session(db, sid)
        (entry,) = audit_log(db)
        assert entry.id == record.id and entry.actor == "anna" and entry.action == "delete_patient"
        assert entry.subject == "patient P-DEL"
        assert entry.details["sessions"] == 2 and sorted(entry.details["session_ids"]) == sorted(
            [sid, change_parameter_sid]
        )
        assert (
            entry.details["frames"] == sim_runs[40.0].q_rad.shape[0] * sim_runs[40.0].q_rad.shape[1]
        )
    for model in (TelemetryChunk, StepMetric, ParameterChange):
        assert (
            _count(database, model, sid) == 0 and _count(database, model, change_parameter_sid) == 0
        )
    with pytest.raises(NotFoundError), database.transaction() as db:
        delete_patient(db, "P-DEL", confirm="P-DEL", actor="anna")
