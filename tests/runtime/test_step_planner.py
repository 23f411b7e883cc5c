"""The per-step optimum's between-steps work off the tick (controller/runtime/step_planner.py):
planned on a thread, put in force at a tick boundary, in order, never for a replaced
controller; offline runs keep the step-end semantics."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from controller.control.optimal import PerStepOptimal, StepPlan
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import make_plant
from controller.runtime.step_planner import StepPlanner, plans_steps
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup
from controller.types import StepRecord


class Counting(PerStepOptimal):
    """The real optimum, with its halves counted and where they ran."""

    def __init__(self) -> None:
        super().__init__()
        self.planned_on: list[str] = []
        self.applied = 0
        self.ended_in_tick = 0

    def end_step(self, record: StepRecord) -> None:
        self.ended_in_tick += 1
        super().end_step(record)

    def plan_step(self, record: StepRecord) -> StepPlan:
        self.planned_on.append(threading.current_thread().name)
        return super().plan_step(record)

    def apply_step_plan(self, plan: StepPlan) -> None:
        self.applied += 1
        super().apply_step_plan(plan)


def _loop(controller: PerStepOptimal, off_tick: bool) -> RealTimeLoop:
    setup = SimulationSetup(seed=2)
    return RealTimeLoop(
        make_plant("sim", setup),
        controller,
        setup,
        clock=ManualClock(),
        plan_steps_off_tick=off_tick,
    )


def _run_steps(loop: RealTimeLoop, steps: int) -> None:
    n = loop.phase.ticks_per_step
    for _ in range(steps * n):
        loop.tick()
        time.sleep(0.002)  # a tick's slack (5 ms at 200 Hz): the planner thread runs meanwhile


@pytest.fixture(scope="module")
def warm() -> None:
    """The optimum's kernels loaded (a loop process warms up so before its first tick)."""
    loop = _loop(Counting(), off_tick=False)
    loop.start()
    try:
        _run_steps(loop, 1)
    finally:
        loop.stop()


def test_the_loop_plans_each_step_off_the_tick_and_applies_it_at_a_boundary(warm: None) -> None:
    controller = Counting()
    loop = _loop(controller, off_tick=True)
    loop.start()
    try:
        _run_steps(loop, 4)
    finally:
        loop.stop()
    assert controller.ended_in_tick == 0, "end_step ran in the tick"
    assert controller.planned_on and set(controller.planned_on) == {"step-planner"}
    assert controller.applied >= 2  # the last plans may still be on their way
    history = np.array(controller.history)
    # in force a few ticks into the next step, so seen from the step after it on
    assert not np.allclose(history[-1], history[0]), "the plans never took effect"


def test_offline_runs_keep_the_step_end_semantics() -> None:
    controller = Counting()
    loop = _loop(controller, off_tick=False)
    loop.start()
    try:
        _run_steps(loop, 2)
    finally:
        loop.stop()
    assert controller.ended_in_tick == 2
    assert set(controller.planned_on) == {threading.current_thread().name}


class _Slow:
    """A planner's client: each plan records the state it started from."""

    kind = "slow"

    def __init__(self) -> None:
        self.state = 0
        self.started_from: list[int] = []

    def plan_step(self, record: object) -> int:
        self.started_from.append(self.state)
        time.sleep(0.01)
        return self.state + 1

    def apply_step_plan(self, plan: int) -> None:
        self.state = plan


def _wait_apply(planner: StepPlanner, controller: object, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if planner.apply_ready(controller):
            return True
        time.sleep(0.001)
    return False


def test_each_plan_starts_from_the_one_before_applied() -> None:
    slow = _Slow()
    assert plans_steps(slow)
    planner = StepPlanner()
    try:
        for _ in range(3):  # three steps end before anything is applied
            planner.submit(slow, None)  # type: ignore[arg-type]
        for _ in range(3):
            assert _wait_apply(planner, slow)
    finally:
        planner.close()
    assert slow.started_from == [0, 1, 2] and slow.state == 3


def test_a_plan_for_a_replaced_controller_is_dropped() -> None:
    old, new = _Slow(), _Slow()
    planner = StepPlanner()
    try:
        planner.submit(old, None)  # type: ignore[arg-type]
        deadline = time.monotonic() + 5.0
        while not old.started_from and time.monotonic() < deadline:
            time.sleep(0.001)
        time.sleep(0.05)
        assert not planner.apply_ready(new)  # a live change of kind came in between
    finally:
        planner.close()
    assert old.state == 0 and new.state == 0
