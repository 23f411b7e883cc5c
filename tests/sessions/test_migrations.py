"""Migrations: the first one builds a schema that later ones upgrade with the data kept."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

from sessions.db import current_revision, head_revision, make_engine, open_database, upgrade
from sessions.models import Base
from sessions.repository import get_session


def test_first_migration_then_upgrade_keeps_the_data(empty_db_url: str) -> None:
    engine = make_engine(empty_db_url)
    upgrade(engine, "0001")
    assert current_revision(engine) == "0001"
    assert "audit_log" not in inspect(engine).get_table_names()
    started = datetime.now(UTC) - timedelta(days=2)
    with engine.begin() as conn:  # what the first release would have written
        conn.execute(
            text(
                "INSERT INTO patients (id, code, affected_side, impairment_notes, created_at) "
                "VALUES (1, 'P-OLD', 'left', '', :t)"
            ),
            {"t": started},
        )
        conn.execute(
            text(
                "INSERT INTO sessions (id, patient_id, plant, exoskeleton_configuration, "
                "controller_kind, controller_params, state, created_at, started_at, "
                "software_version) VALUES (7, 1, 'sim', 'knee', 'fixed', "
                "'{\"stiffness_nm_per_rad\": 30}', 'running', :t, :t, '0.0.1')"
            ),
            {"t": started},
        )
    engine.dispose()
    # The application's start: upgrade, then the old session left running is interrupted.
    database = open_database(empty_db_url)
    try:
        assert current_revision(database.engine) == head_revision()
        with database.session() as db:
            s = get_session(db, 7)
            assert s.state == "interrupted" and s.patient.code == "P-OLD"
            assert s.controller_params == {"stiffness_nm_per_rad": 30}
            assert s.recorded_frames == 0 and s.dropped_frames == 0 and s.owner_pid is None
            assert s.started_at == started
    finally:
        database.close()


def test_migrated_schema_equals_the_models(empty_db_url: str) -> None:
    engine = make_engine(empty_db_url)
    upgrade(engine)
    with engine.connect() as conn:
        diff = compare_metadata(
            MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata
        )
    engine.dispose()
    assert diff == []


def test_downgrade_to_nothing_and_up_again(empty_db_url: str) -> None:
    from alembic import command

    from sessions.db import alembic_config

    engine = make_engine(empty_db_url)
    upgrade(engine)
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "base")
    assert current_revision(engine) is None
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    upgrade(engine)
    assert current_revision(engine) == head_revision()
    engine.dispose()


@pytest.mark.parametrize("revision", ["0001", "0002"])
def test_upgrade_is_idempotent(empty_db_url: str, revision: str) -> None:
    engine = make_engine(empty_db_url)
    upgrade(engine, revision)
    upgrade(engine, revision)
    assert current_revision(engine) == revision
    engine.dispose()
