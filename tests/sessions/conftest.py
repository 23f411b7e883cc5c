"""Fixtures of the session-store tests: every test runs on SQLite and on a real PostgreSQL
(the server: ``postgres_server``, :mod:`tests.postgres`)."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.sim.simulator import Simulator
from controller.system.result import SimulationResult
from controller.system.setup import SimulationSetup
from sessions.db import Database, make_engine, open_database, upgrade
from sessions.repository import create_patient, create_session, get_patient, transition
from sessions.simulation import record_simulation
from tests.postgres import PostgresServer

SIM_SEED = 5
SIM_STEPS = 8
SIM_DAMPING = 2.0


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest) -> str:
    """Each test that needs a database runs once per backend."""
    return request.param


@pytest.fixture
def empty_db_url(backend: str, request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """An empty database: an SQLite file not yet created, or a new PostgreSQL database."""
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'empty.sqlite3'}"
    server: PostgresServer = request.getfixturevalue("postgres_server")
    return server.new_database()


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An SQLite file migrated once; tests get copies."""
    path = tmp_path_factory.mktemp("template") / "exotutor.sqlite3"
    engine = make_engine(f"sqlite:///{path}")
    upgrade(engine)
    engine.dispose()  # checkpoints the WAL into the file
    return path


@pytest.fixture
def database(backend: str, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Database]:
    """The store opened as the application opens it, at the newest schema."""
    if backend == "sqlite":
        path = tmp_path / "exotutor.sqlite3"
        shutil.copyfile(request.getfixturevalue("sqlite_template"), path)
        url = f"sqlite:///{path}"
    else:
        server: PostgresServer = request.getfixturevalue("postgres_server")
        url = server.migrated_database()
    db = open_database(url)
    yield db
    db.close()


@pytest.fixture
def db_url(database: Database) -> str:
    """The URL of :func:`database` (for a second client or a subprocess)."""
    return database.url.render_as_string(hide_password=False)


def simulate(
    stiffness_nm_per_rad: float, steps: int = SIM_STEPS, seed: int = SIM_SEED
) -> SimulationResult:
    """A seeded run of the default knee exoskeleton with the fixed impedance controller."""
    controller = FixedImpedance(stiffness_nm_per_rad, SIM_DAMPING)
    return Simulator(SimulationSetup(seed=seed), controller).run(steps)


@pytest.fixture(scope="session")
def sim_runs() -> dict[float, SimulationResult]:
    """Seeded runs with a weak, a medium and a stiff robot (simulated once per test run)."""
    return {k: simulate(k) for k in (10.0, 40.0, 120.0)}


def record_run(
    database: Database,
    result: SimulationResult,
    *,
    patient_code: str = "P-001",
    started_at: datetime | None = None,
    state: str = "completed",
) -> int:
    """A session of ``patient_code`` holding ``result``; returns its id."""
    stiffness = float(np.max(result.robot_stiffness_nm_per_rad))
    with database.transaction() as db:
        try:
            patient = get_patient(db, patient_code)
        except LookupError:
            patient = create_patient(
                db, patient_code, birth_year=1961, impairment_notes="left MCA stroke, 2025"
            )
        session = create_session(
            db,
            patient,
            controller_kind="fixed",
            controller_params={
                "stiffness_nm_per_rad": stiffness,
                "damping_nms_per_rad": SIM_DAMPING,
            },
        )
        transition(db, session.id, "running")
        if started_at is not None:
            session.started_at = started_at
        record_simulation(db, session.id, result, robot_damping_nms_per_rad=SIM_DAMPING)
        if state != "running":
            transition(db, session.id, state)
        return session.id
