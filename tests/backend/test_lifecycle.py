"""The session lifecycle's refusals without a server: a manager that was never opened (no
watchdog, no audit thread, no standby process, no loop) on a real store and latch file."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.errors import ConflictError
from backend.estop import EStopLatch
from backend.manager import SessionManager
from backend.schemas import SessionIn
from backend.settings import Settings
from sessions.db import Database
from sessions.errors import NotFoundError
from sessions.repository import get_patient, get_session
from sessions.state import SessionState
from tests.backend.conftest import principal


@pytest.fixture
def manager(store: Database, tmp_path: Path) -> Iterator[SessionManager]:
    settings = Settings(data_dir=tmp_path / "data", standby_loop=False)
    manager = SessionManager(settings, store, latch=EStopLatch(tmp_path / "data"))
    yield manager
    manager.close()


def _created(manager: SessionManager, store: Database) -> int:
    thera = principal(store, "thera")
    with store.transaction() as db:
        patient_id = get_patient(db, "P1").id
        body = SessionIn(patient_id=patient_id, exoskeleton="knee", duration_s=60.0)
        session = manager.create(db, body, thera)
        described = manager.describe(session)
    assert described.state == SessionState.CREATED and described.live is None
    assert described.controller["kind"] == "mpc"
    return described.id


def test_a_created_session_is_cancelled_as_aborted_and_then_refuses_everything(
    manager: SessionManager, store: Database
) -> None:
    thera = principal(store, "thera")
    session_id = _created(manager, store)
    with pytest.raises(ConflictError, match="its loop is not running"):
        manager.pause(session_id, thera)
    manager.stop(session_id, thera)
    with store.session() as db:
        session = get_session(db, session_id)
        assert session.state == SessionState.ABORTED
        assert session.end_reason == "cancelled by thera"
    with pytest.raises(ConflictError, match="already ended"):
        manager.stop(session_id, thera)
    with pytest.raises(ConflictError, match="only a created session can start"):
        manager.start(session_id, thera)
    assert manager.running_ids() == [] and manager.viewed_session() is None


def test_the_latched_e_stop_refuses_start_and_resume(
    manager: SessionManager, store: Database
) -> None:
    thera = principal(store, "thera")
    session_id = _created(manager, store)
    asyncio.run(manager.estop.press(thera))
    for action in (manager.start, manager.resume):
        with pytest.raises(ConflictError, match="e-stop is latched"):
            action(session_id, thera)
    with store.session() as db:
        assert get_session(db, session_id).state == SessionState.CREATED


def test_an_unknown_session_is_not_found(manager: SessionManager, store: Database) -> None:
    with pytest.raises(NotFoundError):
        manager.require_session(999)
    with pytest.raises(NotFoundError):
        manager.start(999, principal(store, "thera"))
