"""Engines: the SQLite default in the data directory, its pragmas, and URLs by setting."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from sessions.db import (
    DATA_DIR_ENV,
    DATABASE_URL_ENV,
    SQLITE_BUSY_TIMEOUT_MS,
    SQLITE_FILENAME,
    database_url,
    make_engine,
    open_database,
)
from sessions.errors import StoreConfigError


def test_default_is_an_sqlite_file_in_the_data_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(DATABASE_URL_ENV, raising=False)
    monkeypatch.setenv(DATA_DIR_ENV, str(tmp_path / "data"))
    database = open_database()
    try:
        assert database.url.get_backend_name() == "sqlite"
        assert Path(database.url.database) == tmp_path / "data" / SQLITE_FILENAME
        assert (tmp_path / "data" / SQLITE_FILENAME).exists()
    finally:
        database.close()


def test_xdg_data_home_is_the_fallback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(DATABASE_URL_ENV, raising=False)
    monkeypatch.delenv(DATA_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert Path(database_url().database) == tmp_path / "exotutor" / SQLITE_FILENAME


def test_sqlite_connections_map_no_file_use_foreign_keys_and_a_busy_timeout(
    tmp_path: Path,
) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.sqlite3'}")
    with engine.connect() as conn:
        # the rollback journal and no mmap: nothing of the store is memory-mapped, so a disk
        # that refuses a write gives an error, not a SIGBUS (WAL maps its -shm index)
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "persist"
        assert conn.execute(text("PRAGMA mmap_size")).scalar() == 0
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() == SQLITE_BUSY_TIMEOUT_MS
        assert conn.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
        conn.execute(text("CREATE TABLE t (x INTEGER)"))
        conn.execute(text("INSERT INTO t VALUES (1)"))
    engine.dispose()
    assert not (tmp_path / "x.sqlite3-shm").exists()
    assert not (tmp_path / "x.sqlite3-wal").exists()


def test_a_wal_database_of_an_older_version_is_turned_to_the_rollback_journal(
    tmp_path: Path,
) -> None:
    path = tmp_path / "old.sqlite3"
    old = sqlite3.connect(path)
    assert old.execute("PRAGMA journal_mode=WAL").fetchone()[0] == "wal"
    old.execute("CREATE TABLE t (x INTEGER)")
    old.commit()
    engine = make_engine(f"sqlite:///{path}")
    # the old process still has it open: refused, not mapped
    with pytest.raises(OperationalError, match=r"locked|wal journal mode"), engine.connect():
        pass
    old.close()
    with engine.connect() as conn:  # alone now: converted
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "persist"
        assert conn.execute(text("SELECT count(*) FROM t")).scalar() == 0
    engine.dispose()
    assert not (tmp_path / "old.sqlite3-shm").exists()


def test_the_url_setting_is_used(db_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DATABASE_URL_ENV, db_url)
    database = open_database()
    try:
        expected = "postgresql" if db_url.startswith("postgresql") else "sqlite"
        assert database.url.get_backend_name() == expected
        with database.engine.connect() as conn:
            assert conn.execute(text("SELECT 1")).scalar() == 1
    finally:
        database.close()


def test_postgresql_urls_get_the_installed_psycopg_driver() -> None:
    for url in ("postgresql://u:p@h/db", "postgres://u:p@h/db"):
        assert database_url(url).drivername == "postgresql+psycopg"
    assert database_url("postgresql+psycopg://u@h/db").drivername == "postgresql+psycopg"


def test_a_malformed_url_names_the_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DATABASE_URL_ENV, "not a url")
    with pytest.raises(StoreConfigError, match=DATABASE_URL_ENV):
        database_url()
