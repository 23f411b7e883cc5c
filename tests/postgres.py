"""A throw-away PostgreSQL server for the tests (store, server): the real thing, on loopback.

It is started once per test run from the binaries on the machine, in a temporary directory,
listening on 127.0.0.1 only, on a free port, and stopped at the end. It refuses to run as
root, so as root ``initdb``/``pg_ctl`` run as the ``postgres`` user. Outside CI a machine
without PostgreSQL skips the PostgreSQL variants with a message; with ``CI=true`` that is a
failure. The fixture ``postgres_server`` is registered in ``tests/conftest.py``.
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
from pathlib import Path

import pytest

from backend.devserver import free_port
from sessions.db import make_engine, upgrade

IN_CI = os.environ.get("CI", "").lower() == "true"
PG_USER = "postgres"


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
        self._pg_start()

    def _pg_start(self) -> None:
        data = self.root / "data"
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

    def halt(self) -> None:
        """Stop the server, keeping its data (a fast shutdown: every connection is cut), as
        a clinic's database server that goes away mid-session."""
        self._run(str(self.bindir / "pg_ctl"), "-D", str(self.root / "data"), "-m", "fast",
                  "-w", "stop")  # fmt: skip

    def resume(self) -> None:
        """Start it again after :meth:`halt` (nothing to do while it runs)."""
        running = self._run(str(self.bindir / "pg_ctl"), "-D", str(self.root / "data"), "status")
        if running.returncode != 0:
            self._pg_start()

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
