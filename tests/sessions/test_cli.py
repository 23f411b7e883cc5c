"""The store's commands: the installed ``exotutor`` in a subprocess, as a user runs it, and
the same Typer application in-process (``CliRunner``) for the error paths, to stay fast."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pypdf
import pytest
from typer.testing import CliRunner

from backend.cli import build_app
from sessions.db import DATABASE_URL_ENV, Database, open_database
from sessions.repository import audit_log, get_patient

from .conftest import record_run

app = build_app()

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def exotutor(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    """The installed command in a subprocess, on the database ``url``."""
    env = {**os.environ, DATABASE_URL_ENV: url}
    return subprocess.run(
        [EXE, *args], capture_output=True, text=True, timeout=120, env=env, stdin=subprocess.DEVNULL
    )


def in_process(url: str, *args: str):
    """The same application in this process (stderr kept apart)."""
    return CliRunner().invoke(app, list(args), env={DATABASE_URL_ENV: url}, catch_exceptions=False)


@pytest.fixture
def sqlite_store(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
    database = open_database(url)
    yield url, database
    database.close()


def test_report_json_in_a_subprocess_and_a_missing_session(
    database: Database, db_url: str, sim_runs
) -> None:
    sid = record_run(database, sim_runs[40.0])
    proc = exotutor(db_url, "report", str(sid), "--format", "json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["session"]["id"] == sid and info["patient"] == {"code": "P-001"}
    assert info["session"]["recorded_frames"] == sim_runs[40.0].q_rad.size // 3
    result = in_process(db_url, "report", "999", "--format", "json")
    assert result.exit_code == 2 and "session 999 does not exist" in result.stderr
    assert result.stdout == ""


def test_report_pdf_and_csv_files(sqlite_store, sim_runs, tmp_path: Path) -> None:
    url, database = sqlite_store
    sid = record_run(database, sim_runs[10.0])
    pdf, table = tmp_path / "r.pdf", tmp_path / "m.csv"
    proc = exotutor(url, "report", str(sid), "--format", "pdf", "--out", str(pdf))
    assert proc.returncode == 0, proc.stderr
    assert len(pypdf.PdfReader(pdf).pages) == 2 and "2 pages written" in proc.stderr  # clinical
    result = in_process(url, "report", str(sid), "--technical", "--out", str(pdf))
    assert result.exit_code == 0, result.stderr
    assert len(pypdf.PdfReader(pdf).pages) == 8 and "8 pages written" in result.stderr
    result = in_process(url, "report", str(sid), "--format", "csv", "--out", str(table))
    assert result.exit_code == 0, result.stderr
    rows = list(csv.DictReader(table.open()))
    assert len(rows) == sim_runs[10.0].steps * 6 and rows[0]["joint"] == "hip"
    result = in_process(url, "report", str(sid), "--format", "csv", "--table", "telemetry")
    telemetry = list(csv.reader(io.StringIO(result.stdout)))
    assert len(telemetry) == sim_runs[10.0].q_rad.size // 3 + 1
    result = in_process(url, "report", str(sid), "--format", "xlsx")
    assert result.exit_code == 2
    assert "--format 'xlsx': allowed values are pdf, csv, json" in result.stderr
    result = in_process(url, "report", "77", "--out", str(tmp_path / "none.pdf"))
    assert result.exit_code == 2 and not (tmp_path / "none.pdf").exists()


def test_patient_deletion_asks_for_confirmation(database: Database, db_url: str, sim_runs) -> None:
    record_run(database, sim_runs[10.0], patient_code="P-GONE")
    result = in_process(db_url, "patients", "delete", "P-GONE")  # no terminal to ask on
    assert result.exit_code == 2 and "--confirm P-GONE" in result.stderr
    result = in_process(db_url, "patients", "delete", "P-GONE", "--confirm", "P-GON")
    assert result.exit_code == 2 and "confirm" in result.stderr
    with database.session() as db:
        assert get_patient(db, "P-GONE").sessions
    result = in_process(
        db_url, "patients", "delete", "P-GONE", "--confirm", "P-GONE", "--actor", "anna"
    )
    assert result.exit_code == 0, result.stderr
    assert "1 session(s)" in result.stdout
    with database.session() as db:
        (entry,) = audit_log(db)
        assert entry.actor == "anna" and entry.subject == "patient P-GONE"


def test_progress_and_sessions_list(database: Database, db_url: str, sim_runs) -> None:
    first = record_run(database, sim_runs[10.0])
    record_run(database, sim_runs[120.0])
    result = in_process(db_url, "progress", "P-001", "--json")
    assert result.exit_code == 0, result.stderr
    info = json.loads(result.stdout)
    assert [s["session_id"] for s in info["sessions"]] == [first, first + 1]
    change = info["last_vs_previous"]["joints"]["knee"]["robot_stiffness_nm_per_rad"]
    assert change["previous"] == pytest.approx(10.0) and change["last"] == pytest.approx(120.0)
    result = in_process(db_url, "sessions", "list", "--patient", "P-001")
    assert result.exit_code == 0 and result.stdout.count("completed") == 2
    result = in_process(db_url, "progress", "P-404")
    assert result.exit_code == 2 and "patient 'P-404' does not exist" in result.stderr


def test_users_disable_enable_passwd_revoke_tokens(sqlite_store) -> None:
    from sqlalchemy import select

    from sessions.models import User
    from sessions.passwords import verify_password

    url, database = sqlite_store

    def state() -> tuple[bool, int, str]:
        with database.session() as db:
            user = db.scalar(select(User).where(User.username == "nina"))
            assert user is not None
            return user.disabled, user.token_version, user.password_hash

    def run(*args: str, stdin: str | None = None):
        return CliRunner().invoke(
            app, list(args), input=stdin, env={DATABASE_URL_ENV: url}, catch_exceptions=False
        )

    assert run("users", "add", "nina", "--password-stdin", stdin="first-password\n").exit_code == 0
    assert state()[:2] == (False, 0)
    assert run("users", "disable", "nina").exit_code == 0
    assert state()[:2] == (True, 1)
    assert run("users", "enable", "nina").exit_code == 0
    assert state()[:2] == (False, 2)
    done = run("users", "passwd", "nina", "--password-stdin", stdin="second-password\n")
    assert done.exit_code == 0
    disabled, version, stored = state()
    assert not disabled and version == 3 and verify_password("second-password", stored)
    short = run("users", "passwd", "nina", "--password-stdin", stdin="short\n")
    assert short.exit_code == 2 and "user.password" in short.output
    assert run("users", "disable", "nobody").exit_code == 2
