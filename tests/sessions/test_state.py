"""The session state machine: the allowed changes pass, every other one is refused."""

from __future__ import annotations

import itertools

import pytest

from sessions.db import Database
from sessions.errors import IllegalTransitionError, StoreConfigError
from sessions.repository import create_patient, create_session, get_session, transition
from sessions.state import SessionState, check_transition

S = SessionState
# The issues' machine, written out by hand: created → starting → running ⇄ paused → completed |
# aborted | interrupted, and a session may be aborted before it starts (or while it starts).
ALLOWED = {
    (S.CREATED, S.STARTING),
    (S.CREATED, S.RUNNING),
    (S.CREATED, S.ABORTED),
    (S.STARTING, S.RUNNING),
    *((S.STARTING, b) for b in (S.COMPLETED, S.ABORTED, S.INTERRUPTED)),
    (S.RUNNING, S.PAUSED),
    (S.PAUSED, S.RUNNING),
    *((a, b) for a in (S.RUNNING, S.PAUSED) for b in (S.COMPLETED, S.ABORTED, S.INTERRUPTED)),
}


@pytest.mark.parametrize(("old", "new"), list(itertools.product(S, S)))
def test_every_pair_of_states(old: SessionState, new: SessionState) -> None:
    if (old, new) in ALLOWED:
        assert check_transition(old, new) is new
    else:
        with pytest.raises(IllegalTransitionError, match=f"{old.value} → {new.value}"):
            check_transition(old, new)


def test_unknown_state_names_the_allowed_ones() -> None:
    with pytest.raises(StoreConfigError, match=r"session\.state = 'finished'.*completed"):
        check_transition("running", "finished")


def _new_session(database: Database) -> int:
    with database.transaction() as db:
        patient = create_patient(db, "P-100")
        return create_session(db, patient, controller_kind="transparent").id


def test_a_session_lives_through_the_machine_in_the_store(database: Database) -> None:
    sid = _new_session(database)
    for state in ("running", "paused", "running", "completed"):
        with database.transaction() as db:
            transition(db, sid, state, reason="done" if state == "completed" else None)
    with database.session() as db:
        s = get_session(db, sid)
        assert s.state == "completed" and s.end_reason == "done"
        assert s.started_at is not None and s.ended_at is not None
        assert s.started_at <= s.ended_at and s.started_at.tzinfo is not None


def test_illegal_transitions_are_refused_and_change_nothing(database: Database) -> None:
    sid = _new_session(database)
    with (
        pytest.raises(IllegalTransitionError, match="created → paused"),
        database.transaction() as db,
    ):
        transition(db, sid, "paused")
    with database.transaction() as db:
        transition(db, sid, "running")
        transition(db, sid, "aborted", reason="patient tired")
    for state in ("running", "completed", "paused", "interrupted"):
        with (
            pytest.raises(IllegalTransitionError, match="final state"),
            database.transaction() as db,
        ):
            transition(db, sid, state)
    with database.session() as db:
        s = get_session(db, sid)
        assert s.state == "aborted" and s.end_reason == "patient tired"
