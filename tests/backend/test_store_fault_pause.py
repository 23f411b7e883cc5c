"""``store_fault = "pause"``: a store that stops taking writes pauses the running sessions at zero
torque; when it is back the stored state follows and Resume brings help back. The default walks
on (``continue``)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.estimates import shutdown_estimators
from backend.estop import EStopLatch
from backend.manager import SessionManager
from backend.schemas import SessionIn
from backend.settings import Settings
from sessions.db import Database
from sessions.repository import get_patient, get_session
from tests.backend.conftest import principal
from tests.sessions.test_recorder import _WriteLock


def _until(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


@pytest.fixture
def pausing(store: Database, tmp_path: Path) -> Iterator[SessionManager]:
    settings = Settings(data_dir=tmp_path / "data", standby_loop=False, store_fault="pause")
    manager = SessionManager(settings, store, latch=EStopLatch(tmp_path / "data")).open()
    yield manager
    manager.close()
    shutdown_estimators()  # the server's estimate worker, which its process would take along


def _state(store: Database, session_id: int) -> str:
    with store.session() as db:
        return get_session(db, session_id).state


def test_the_default_walks_on() -> None:
    assert Settings().store_fault == "continue"


def test_a_store_fault_pauses_at_zero_torque_and_the_store_follows_when_back(
    pausing: SessionManager, store: Database
) -> None:
    thera = principal(store, "thera")
    with store.transaction() as db:
        body = SessionIn(patient_id=get_patient(db, "P1").id, exoskeleton="knee", duration_s=120)
        session_id = pausing.create(db, body, thera).id
    pausing.start(session_id, thera)
    assert _until(lambda: _state(store, session_id) == "running", 120.0)
    runtime = pausing.runtime(session_id)
    assert runtime is not None
    lock = _WriteLock(str(store.url.render_as_string(hide_password=False)))
    lock.thread.start()  # another client holds the write lock: the recorder's commits fail
    assert lock.acquired.wait(10)
    try:
        assert _until(lambda: not store.health.available, 30.0), "no failed commit reported"
        assert _until(lambda: runtime.status().run_state == "paused", 10.0)
        time.sleep(0.1)
        frame = runtime.latest_frame()
        assert frame is not None and np.all(frame.tau_command_nm == 0.0)
        assert any("database is unavailable" in m for _, m in runtime.recent_events)
    finally:
        lock.release.set()
        lock.thread.join(10)
    assert _until(lambda: store.health.available, 30.0)
    assert _until(lambda: _state(store, session_id) == "paused", 30.0)  # the store follows
    assert runtime.status().run_state == "paused"  # and help stays off until Resume
    pausing.resume(session_id, thera)
    assert _until(lambda: runtime.status().run_state == "running", 10.0)
    assert _state(store, session_id) == "running"
    spool = runtime.spool_path
    assert spool is not None and spool.exists()
    pausing.stop(session_id, thera)
    assert runtime.recorder is not None and runtime.recorder.stats.backlog == 0
    assert not spool.exists()  # every row committed, the session ended: the spool is gone
