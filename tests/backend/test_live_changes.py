"""The live-change policy without a server: a real store, the real installation limits, and
a stand-in for the running loop process (its replies and the stiffness it has in force)."""

from __future__ import annotations

import re
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select

from backend.errors import ConflictError
from backend.limits import InstallationLimits
from backend.live_changes import LiveChanges
from backend.settings import Settings
from backend.throttle import RateLimitError
from controller.errors import ConfigError
from controller.runtime.commands import CommandReply, SetControllerParams, SetWeights
from sessions.db import Database
from sessions.models import ParameterChange
from sessions.repository import create_session, get_patient, get_session, transition
from sessions.state import SessionState
from tests.backend.conftest import principal


class FakeLoop:
    """Stands in for a running knee loop: records the commands, answers as told."""

    def __init__(self, knee_stiffness: float = 30.0, ok: bool = True, tick: int = 500) -> None:
        self.commands: list[object] = []
        self.ok = ok
        self.tick = tick
        self.process = SimpleNamespace(ready=True)
        self.setup = SimpleNamespace(
            dt_s=0.002, exoskeleton=SimpleNamespace(active_mask=np.array([False, True, False]))
        )
        self._frame = SimpleNamespace(
            subphase=1, robot_stiffness_nm_per_rad=np.array([0.0, knee_stiffness, 0])
        )

    def command(self, command: object) -> CommandReply:
        self.commands.append(command)
        message = "applied" if self.ok else "refused: the controller says no"
        return CommandReply(self.ok, message, SimpleNamespace(tick=self.tick))  # type: ignore[arg-type]

    def latest_frame(self) -> Any:
        return self._frame


def _session(store: Database, kind: str = "mpc") -> int:
    with store.transaction() as db:
        return create_session(db, get_patient(db, "P1"), controller_kind=kind).id


def _changes(store: Database) -> list[tuple[Any, ...]]:
    with store.session() as db:
        rows = db.scalars(select(ParameterChange).order_by(ParameterChange.id))
        return [(r.parameter, r.new_value, r.reason, r.t_s) for r in rows]


@pytest.fixture
def loops() -> dict[int, FakeLoop]:
    return {}


@pytest.fixture
def live(store: Database, loops: dict[int, FakeLoop]) -> LiveChanges:
    settings = Settings(live_changes_per_s=100.0, stiffness_step_limit_nm_per_rad=20.0)
    limits = InstallationLimits.from_settings(settings)
    return LiveChanges(settings, store, limits, loops.get)  # type: ignore[arg-type]


def test_weights_reach_the_loop_first_then_the_record_with_the_loop_time(
    live: LiveChanges, store: Database, loops: dict[int, FakeLoop]
) -> None:
    session_id = _session(store)
    loops[session_id] = loop = FakeLoop(tick=500)
    values = live.set_weights(session_id, 2.0e4, 2.0, principal(store, "thera"))
    assert values == {"alpha": 2.0e4, "beta": 2.0}
    assert loop.commands == [SetWeights(2.0e4, 2.0)]
    assert _changes(store) == [("alpha", 2.0e4, "weights", 1.0), ("beta", 2.0, "weights", 1.0)]


def test_a_refusal_of_the_loop_leaves_the_store_as_it_was(
    live: LiveChanges, store: Database, loops: dict[int, FakeLoop]
) -> None:
    session_id = _session(store)
    loops[session_id] = FakeLoop(ok=False)
    with pytest.raises(ConfigError, match="the controller says no"):
        live.set_weights(session_id, 2.0e4, 2.0, principal(store, "thera"))
    assert _changes(store) == []


def test_who_may_what_and_on_which_session(
    live: LiveChanges, store: Database, loops: dict[int, FakeLoop]
) -> None:
    thera, res = principal(store, "thera"), principal(store, "res")
    session_id = _session(store)
    with pytest.raises(ConfigError, match="alpha"):  # outside the clinical bounds
        live.set_weights(session_id, 1.0e7, 1.0, thera)
    live.set_weights(session_id, 1.0e7, 1.0, res)  # a researcher's bounds are the controller's
    with pytest.raises(ConflictError, match="no cost weights"):
        live.set_weights(_session(store, "fixed"), 2.0e4, 1.0, thera)
    with store.transaction() as db:
        transition(db, session_id, SessionState.ABORTED, reason="the patient did not come")
    with pytest.raises(ConflictError, match="can no longer change"):
        live.set_weights(session_id, 2.0e4, 1.0, thera)
    starting = _session(store)
    loops[starting] = FakeLoop()
    loops[starting].process.ready = False
    with pytest.raises(ConflictError, match="starting"):
        live.set_weights(starting, 2.0e4, 1.0, thera)


def test_the_change_budget_counts_each_session_apart(store: Database) -> None:
    settings = Settings(live_changes_per_s=1.0)
    live = LiveChanges(settings, store, InstallationLimits.from_settings(settings), {}.get)
    thera = principal(store, "thera")
    first, second = _session(store), _session(store)
    live.set_weights(first, 2.0e4, 1.0, thera)
    live.set_weights(first, 2.0e4, 1.0, thera)  # the burst is two changes
    with pytest.raises(RateLimitError):
        live.set_weights(first, 2.0e4, 1.0, thera)
    live.set_weights(second, 2.0e4, 1.0, thera)


def test_a_stiffness_increase_is_bounded_by_the_step_limit_a_decrease_is_not(
    live: LiveChanges, store: Database, loops: dict[int, FakeLoop]
) -> None:
    res = principal(store, "res")
    session_id = _session(store)
    loops[session_id] = loop = FakeLoop(knee_stiffness=30.0)
    with pytest.raises(ConfigError, match=re.escape("stiffness_nm_per_rad = 60.0: a step of 30.0")):
        live.set_controller(session_id, {"stiffness_nm_per_rad": 60.0}, res)
    assert loop.commands == []
    kind, params = live.set_controller(session_id, {"stiffness_nm_per_rad": 50.0}, res)
    assert kind == "mpc" and params["stiffness_nm_per_rad"] == 50.0
    live.set_controller(session_id, {"stiffness_nm_per_rad": 5.0}, res)
    assert loop.commands == [
        SetControllerParams({"stiffness_nm_per_rad": 50.0}, None),
        SetControllerParams({"stiffness_nm_per_rad": 5.0}, None),
    ]


def test_a_new_controller_kind_is_recorded_as_one_change(
    live: LiveChanges, store: Database, loops: dict[int, FakeLoop]
) -> None:
    session_id = _session(store)
    loops[session_id] = loop = FakeLoop(knee_stiffness=30.0)
    kind, params = live.set_controller(session_id, {"kind": "fixed"}, principal(store, "res"))
    assert kind == "fixed" and params == {
        "stiffness_nm_per_rad": 30.0,
        "damping_nms_per_rad": 2.0,
        "damping_on": "velocity",
    }
    assert loop.commands == [SetControllerParams(params, "fixed")]
    assert _changes(store) == [("kind", "fixed", "controller", 1.0)]
    with store.session() as db:
        assert get_session(db, session_id).controller_kind == "fixed"
    with pytest.raises(ConfigError, match="at least one"):
        live.set_controller(session_id, {}, principal(store, "res"))
