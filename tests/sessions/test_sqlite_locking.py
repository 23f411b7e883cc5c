"""SQLite: write transactions take the lock at BEGIN, so read-then-write never fails at once."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import pytest
from sqlalchemy import select

from sessions.db import open_database
from sessions.repository import create_patient


def test_a_transaction_holds_the_write_lock_from_its_start(tmp_path: Path) -> None:
    path = tmp_path / "store.sqlite"
    database = open_database(f"sqlite:///{path}")
    other = sqlite3.connect(path, timeout=0.05, isolation_level=None)
    try:
        with database.transaction(), pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
        other.execute("BEGIN IMMEDIATE")  # released at commit
        other.execute("ROLLBACK")
        with database.session() as db:  # a read session does not lock writers out
            db.execute(select(1))
            other.execute("BEGIN IMMEDIATE")
            other.execute("ROLLBACK")
    finally:
        other.close()
        database.close()


def test_concurrent_read_then_write_transactions_all_succeed(tmp_path: Path) -> None:
    database = open_database(f"sqlite:///{tmp_path / 'store.sqlite'}")
    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(15):
                with database.transaction() as db:
                    create_patient(db, f"T{k}-{i}")  # reads (code taken?) then inserts
        except BaseException as err:
            errors.append(err)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    database.close()
    assert not errors, errors[0]
