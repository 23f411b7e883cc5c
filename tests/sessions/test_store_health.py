"""The store's health: one answer to whether the store takes writes, its changes heard once,
faults told from bugs, and the watch that probes a real SQLite store."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

from sqlalchemy.exc import IntegrityError, OperationalError

from sessions.db import open_database
from sessions.store_health import StoreHealth, StoreStatus, StoreWatch, is_store_fault


def test_a_fault_and_its_end_are_each_heard_once() -> None:
    health = StoreHealth()
    heard: list[StoreStatus] = []
    health.add_listener(heard.append)
    assert health.status().as_json() == {
        "available": True,
        "since": None,
        "reason": "",
        "faults": 0,
    }
    before = time.time()
    health.report_failure("disk I/O error")
    health.report_failure("database or disk is full")  # the same fault goes on
    status = health.status()
    assert not status.available and status.faults == 2
    assert status.reason == "database or disk is full"
    assert status.since_wall_s is not None and status.since_wall_s >= before - 1.0
    assert status.as_json()["since"].endswith("+00:00")
    health.report_ok()
    health.report_ok()
    assert [s.available for s in heard] == [False, True]
    assert health.status().faults == 2 and health.available


def test_a_listener_that_fails_does_not_fail_the_writer() -> None:
    health = StoreHealth()

    def broken(_status: StoreStatus) -> None:
        raise RuntimeError("listener bug")

    health.add_listener(broken)
    health.report_failure("database is locked")
    assert not health.available


def test_faults_of_the_store_are_told_from_bugs() -> None:
    locked = OperationalError("INSERT", {}, sqlite3.OperationalError("database is locked"))
    assert is_store_fault(locked)
    assert is_store_fault(sqlite3.OperationalError("disk I/O error"))
    assert not is_store_fault(IntegrityError("INSERT", {}, sqlite3.IntegrityError("UNIQUE")))
    assert not is_store_fault(ValueError("not the store"))


def test_the_watch_sees_a_store_that_cannot_be_written_and_its_return(tmp_path: Path) -> None:
    database = open_database(f"sqlite:///{tmp_path / 'exotutor.sqlite3'}")
    try:
        health = StoreHealth()
        watch = StoreWatch(database.probe, health)
        assert watch.probe_once() and health.available
        blocked = sqlite3.connect(tmp_path / "exotutor.sqlite3", isolation_level=None)
        blocked.execute("BEGIN EXCLUSIVE")  # another process's writer, past the busy timeout
        try:
            assert not watch.probe_once()  # after the 5 s busy timeout
        finally:
            blocked.execute("ROLLBACK")
            blocked.close()
        assert not health.available and "locked" in health.status().reason
        assert watch.probe_once() and health.available
    finally:
        database.close()
