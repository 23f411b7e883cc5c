"""Fixtures of the session-store tests: every test runs on SQLite and on a real PostgreSQL.

The PostgreSQL server is started once per test run from the binaries on the machine, in a
temporary directory, listening on 127.0.0.1 only, on a free port, and stopped at the end.
It refuses to run as root, so as root ``initdb``/``pg_ctl`` run as the ``postgres`` user.
Outside CI a machine without PostgreSQL skips the PostgreSQL variants with a message; with
``CI=true`` that is a failure.
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from backend.devserver import free_port
from controller.controllers import FixedImpedance
from controller.simulator import SimulationResult, SimulationSetup, Simulator
from sessions.db import Database, make_engine, open_database, upgrade
from sessions.repository import create_patient, create_session, get_patient, transition
from sessions.simulation import record_simulation

IN_CI = os.environ.get("CI", "").lower() == "true"
PG_USER = "postgres"
SIM_SEED = 5
SIM_STEPS = 8
SIM_DAMPING = 2.0


def _pg_bindir() -> Path | None:
    if os.environ.get("EXOTUTOR_PG_BINDIR"):
        return Path(os.environ["EXOTUTOR_PG_BINDIR"])
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"), key=lambda p: int(p.split("/")[4])
    )
    if found:
        return Path(found[-1]).parent
    pg_ctl = shutil.which("pg_ctl")
    return Path(pg_ctl).parent if pg_ctl else None


@dataclass
class PostgresServer:
    """A throw-away PostgreSQL cluster; :meth:`new_database` gives each test an empty one."""

    bindir: Path
    root: Path
    port: int
    as_root: bool
    _counter: itertools.count
    _template: bool = False

    def _run(self, *args: str) -> subprocess.CompletedProcess[str]:
        cmd = list(args)
        if self.as_root:
            cmd = ["runuser", "-u", PG_USER, "--", *cmd]
        return subprocess.run(cmd, capture_output=True, text=True, cwd=self.root, timeout=60)

    def start(self) -> None:
        data = self.root / "data"
        init = self._run(
            str(self.bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", PG_USER,
            "-E", "UTF8", "--no-sync",
        )  # fmt: skip
        if init.returncode != 0:
            raise RuntimeError(f"initdb failed: {init.stderr.strip() or init.stdout.strip()}")
        options = (
            f"-h 127.0.0.1 -p {self.port} -k {self.root} "
            "-c fsync=off -c synchronous_commit=off -c full_page_writes=off"
        )
        started = self._run(
            str(self.bindir / "pg_ctl"), "-D", str(data), "-l", str(self.root / "server.log"),
            "-w", "-t", "30", "-o", options, "start",
        )  # fmt: skip
        if started.returncode != 0:
            log = (
                (self.root / "server.log").read_text()
                if (self.root / "server.log").exists()
                else ""
            )
            raise RuntimeError(f"pg_ctl start failed: {started.stderr.strip()} {log[-2000:]}")

    def stop(self) -> None:
        self._run(
            str(self.bindir / "pg_ctl"),
            "-D",
            str(self.root / "data"),
            "-m",
            "immediate",
            "-w",
            "stop",
        )
        shutil.rmtree(self.root, ignore_errors=True)

    def url(self, database: str) -> str:
        return f"postgresql://{PG_USER}@127.0.0.1:{self.port}/{database}"

    def _create(self, name: str, template: str = "template1") -> str:
        import psycopg

        dsn = f"host=127.0.0.1 port={self.port} user={PG_USER} dbname=postgres"
        with psycopg.connect(dsn, autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name} TEMPLATE {template}")
        return self.url(name)

    def new_database(self) -> str:
        """An empty database."""
        return self._create(f"exotutor_test_{next(self._counter)}")

    def migrated_database(self) -> str:
        """A database at the newest schema: a copy of one migrated once (faster)."""
        if not self._template:
            engine = make_engine(self._create("exotutor_template"))
            upgrade(engine)
            engine.dispose()  # a template must have no connections
            self._template = True
        return self._create(f"exotutor_test_{next(self._counter)}", "exotutor_template")


def _unavailable(reason: str) -> None:
    message = f"PostgreSQL variants cannot run: {reason}"
    if IN_CI:
        pytest.fail(f"{message} (CI=true: PostgreSQL is required)", pytrace=False)
    pytest.skip(f"{message}; skipped outside CI (with CI=true this fails)")


def _ensure_pg_user() -> None:
    try:
        pwd.getpwnam(PG_USER)
    except KeyError:
        if not IN_CI:
            _unavailable(f"no '{PG_USER}' OS user to run the server as (the server refuses root)")
        made = subprocess.run(
            ["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", PG_USER],
            capture_output=True,
            text=True,
        )
        if made.returncode != 0:
            _unavailable(f"no '{PG_USER}' OS user and useradd failed: {made.stderr.strip()}")


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    """The test run's PostgreSQL server (skips or fails when it cannot start; see module)."""
    bindir = _pg_bindir()
    if bindir is None or not (bindir / "initdb").exists():
        _unavailable("no PostgreSQL server binaries (initdb, pg_ctl) found")
    assert bindir is not None
    as_root = os.geteuid() == 0
    if as_root:
        _ensure_pg_user()
    root = Path(tempfile.mkdtemp(prefix="exotutor-pg-"))
    if as_root:
        entry = pwd.getpwnam(PG_USER)
        os.chown(root, entry.pw_uid, entry.pw_gid)
    server = PostgresServer(bindir, root, free_port(), as_root, itertools.count())
    try:
        server.start()
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as err:
        server.stop()
        _unavailable(str(err))
    yield server
    server.stop()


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
