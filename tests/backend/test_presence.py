"""Hand-over and link loss on a fake clock, without a server or a thread: the test calls the
watch itself. The loop's side is a recorder of what the policies asked for (a real loop
process is what it stands in for); the audit writer and its store are real."""

from __future__ import annotations

import pytest

from backend.errors import ConflictError
from backend.estop import AuditWriter
from backend.presence import Presence
from backend.schemas import LinkLossIn
from backend.security import Principal
from sessions.db import Database
from tests.backend.conftest import audit_actions, principal


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class LoopActions:
    """What the policies asked of each loop, in order."""

    def __init__(self) -> None:
        self.calls: list[tuple[object, ...]] = []

    def log_event(self, session_id: int, kind: str, message: str) -> None:
        self.calls.append(("log", session_id, kind))

    def set_assistance(self, session_id: int, scale: float, ramp_s: float) -> None:
        self.calls.append(("assist", session_id, scale, ramp_s))

    def abort(self, session_id: int, reason: str) -> None:
        self.calls.append(("abort", session_id))


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def loops() -> LoopActions:
    return LoopActions()


@pytest.fixture
def presence(clock: Clock, loops: LoopActions, audit: AuditWriter) -> Presence:
    return Presence(loops, audit, clock)


@pytest.fixture
def thera(store: Database) -> Principal:
    return principal(store, "thera")


def test_a_session_driven_only_by_rest_never_arms_the_watch(
    presence: Presence, clock: Clock, loops: LoopActions
) -> None:
    presence.watch(1, LinkLossIn(policy="stop", timeout_s=1.0))
    clock.now += 3600.0
    assert presence.check(clock.now) == []
    assert loops.calls == []
    assert presence.link_loss(1) == "ok"
    assert presence.link_loss(2) is None  # not watched


def test_ramp_to_transparent_after_timeout_and_back_when_the_client_returns(
    presence: Presence, clock: Clock, loops: LoopActions, thera: Principal
) -> None:
    presence.watch(1, LinkLossIn(policy="ramp", timeout_s=2.0, ramp_s=4.0))
    client = presence.connect(1, thera, "tablet")
    clock.now += 1.5
    presence.seen(client)  # a heartbeat
    clock.now += 2.0
    assert presence.check(clock.now) == []  # silent for exactly timeout_s: still there
    clock.now += 0.1
    assert presence.check(clock.now) == [(1, "lost")]
    assert presence.link_loss(1) == "lost"
    assert loops.calls == [("log", 1, "link_loss"), ("assist", 1, 0.0, 4.0)]
    clock.now += 10.0
    assert presence.check(clock.now) == []  # once per episode
    presence.seen(client)
    assert presence.check(clock.now) == [(1, "restored")]
    assert loops.calls[2:] == [("log", 1, "link_restored"), ("assist", 1, 1.0, 4.0)]
    assert presence.link_loss(1) == "ok"


@pytest.mark.parametrize(
    ("policy", "acted"),
    [("hold", [("log", 1, "link_loss")]), ("stop", [("log", 1, "link_loss"), ("abort", 1)])],
)
def test_hold_only_logs_and_stop_aborts(
    presence: Presence,
    clock: Clock,
    loops: LoopActions,
    thera: Principal,
    policy: str,
    acted: list[tuple[object, ...]],
) -> None:
    presence.watch(1, LinkLossIn(policy=policy, timeout_s=1.0))
    client = presence.connect(1, thera)
    presence.disconnect(client)  # the tab closed: gone, not only silent
    clock.now += 1.01
    assert presence.check(clock.now) == [(1, "lost")]
    assert loops.calls == acted


def test_a_forgotten_session_runs_no_policy(
    presence: Presence, clock: Clock, loops: LoopActions, thera: Principal
) -> None:
    presence.watch(1, LinkLossIn(policy="stop", timeout_s=1.0))
    presence.connect(1, thera)
    presence.forget(1)  # its loop ended
    clock.now += 5.0
    assert presence.check(clock.now) == [] and loops.calls == []


def test_take_control_demotes_the_other_screens_of_that_session_only(
    presence: Presence, store: Database, audit: AuditWriter, thera: Principal
) -> None:
    res = principal(store, "res")
    first = presence.connect(1, thera, "ward-pc")
    second = presence.connect(1, res, "tablet")
    elsewhere = presence.connect(2, thera, "ward-pc")
    assert presence.take_control(second, res) == ["thera (ward-pc)"]
    assert not presence.controlling(first) and presence.demoted_by(first) == "res"
    assert presence.controlling(second) and presence.demoted_by(second) == ""
    assert presence.controlling(elsewhere)
    assert presence.controllers(1) == [{"username": "res", "device": "tablet"}]
    assert audit_actions(store, audit) == [("res", "take_control", "session 1")]
    # a page reload of the demoted screen (its old socket not closed yet) stays an observer
    again = presence.connect(1, thera, "ward-pc")
    presence.disconnect(first)
    assert not presence.controlling(again)
    presence.disconnect(second)
    with pytest.raises(ConflictError):
        presence.take_control(second, res)


def test_an_observers_messages_do_not_keep_the_link(
    presence: Presence, clock: Clock, loops: LoopActions, store: Database, thera: Principal
) -> None:
    res = principal(store, "res")
    presence.watch(1, LinkLossIn(policy="hold", timeout_s=1.0))
    demoted = presence.connect(1, thera)
    taker = presence.connect(1, res)
    presence.take_control(taker, res)
    presence.disconnect(taker)
    clock.now += 0.9
    presence.seen(demoted)
    clock.now += 0.2
    assert presence.check(clock.now) == [(1, "lost")]
