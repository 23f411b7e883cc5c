"""The sites migration on a store made at the previous head with data in it: a site
``default`` holds every user and patient afterwards, and nothing else is lost (a rebuilt
table must not cascade into its children)."""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import func, select, text

from sessions.db import current_revision, head_revision, make_engine, open_database, upgrade
from sessions.models import DEFAULT_SITE, ParameterChange, Patient, Site, SiteMember, User
from sessions.repository import get_session


def test_existing_users_and_patients_move_to_site_default(empty_db_url: str) -> None:
    engine = make_engine(empty_db_url)
    upgrade(engine, "0004")
    t = datetime.now(UTC)
    with engine.begin() as conn:
        for uid, name, role in ((1, "anna", "therapist"), (2, "rhea", "researcher")):
            conn.execute(
                text(
                    "INSERT INTO users (id, username, role, password_hash, created_at, "
                    "disabled, token_version) VALUES (:id, :n, :r, 'x', :t, false, 0)"
                ),
                {"id": uid, "n": name, "r": role, "t": t},
            )
        for pid, code in ((1, "P-A"), (2, "P-B")):
            conn.execute(
                text(
                    "INSERT INTO patients (id, code, affected_side, impairment_notes, "
                    "created_at) VALUES (:id, :c, 'left', 'notes', :t)"
                ),
                {"id": pid, "c": code, "t": t},
            )
        conn.execute(
            text(
                "INSERT INTO sessions (id, patient_id, therapist_id, plant, "
                "exoskeleton_configuration, controller_kind, controller_params, state, "
                "created_at, software_version, recorded_frames, dropped_frames, notes) "
                "VALUES (5, 2, 1, 'sim', 'knee', 'mpc', '{}', 'completed', :t, '0.1', 0, 0, "
                "'walked well')"
            ),
            {"t": t},
        )
        conn.execute(
            text(
                "INSERT INTO parameter_changes (id, session_id, changed_at, user_id, "
                "parameter, old_value, new_value, reason) "
                "VALUES (1, 5, :t, 1, 'alpha', '1', '2', 'test')"
            ),
            {"t": t},
        )
    engine.dispose()
    database = open_database(empty_db_url)  # the application's start upgrades
    try:
        assert current_revision(database.engine) == head_revision()
        with database.session() as db:
            site = db.scalar(select(Site).where(Site.name == DEFAULT_SITE))
            assert site is not None
            assert {p.code: p.site_id for p in db.scalars(select(Patient))} == {
                "P-A": site.id,
                "P-B": site.id,
            }
            members = {(m.user_id, m.site_id, m.role) for m in db.scalars(select(SiteMember))}
            assert members == {(1, site.id, "member"), (2, site.id, "member")}
            assert db.scalar(select(func.count()).select_from(User)) == 2
            session = get_session(db, 5)  # the patients' rebuild kept their sessions
            assert session.patient.code == "P-B" and session.notes == "walked well"
            assert db.scalar(select(func.count()).select_from(ParameterChange)) == 1
    finally:
        database.close()
