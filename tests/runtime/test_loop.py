"""The fixed-rate runner on an injected clock, its commands, and the blocks it calls."""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from controller.control.base import FixedImpedance
from controller.errors import ConfigError
from controller.runtime.commands import (
    GetStatus,
    Pause,
    Resume,
    SetControllerParams,
    SetWeights,
    Start,
    Stop,
)
from controller.runtime.loop import RealTimeLoop
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import (
    LatenessHistogram,
    ManualClock,
    MonotonicClock,
    Pacer,
    TimingSummary,
)
from controller.system.setup import SimulationSetup
from controller.types import StepRecord


def test_pacer_keeps_absolute_deadlines_and_counts_overruns() -> None:
    clock = ManualClock(t0=100.0)
    pacer = Pacer(0.005, clock)
    pacer.start()
    for k in range(4):
        assert pacer.wait() == 0.0
        assert pacer.deadline == pytest.approx(100.0 + 0.005 * k)
        clock.advance(0.001)  # work well inside the period
        assert not pacer.end_tick()
    # A tick that works 1.5 periods: a miss; the next tick starts 2.5 ms late.
    pacer.wait()
    clock.advance(0.0075)
    assert pacer.end_tick()
    assert pacer.wait() == pytest.approx(0.0025)
    assert pacer.deadline == pytest.approx(100.025) and pacer.skipped == 0
    # One that works 2.4 periods: the deadline already a period gone is skipped, the loop
    # runs the newest one (no burst of catch-up ticks) and stays on the grid.
    clock.advance(0.012 - 0.0025)
    assert pacer.end_tick()
    late = pacer.wait()
    assert pacer.skipped == 1 and pacer.misses == 2
    assert late == pytest.approx(0.002)
    assert pacer.deadline == pytest.approx(100.0 + 0.005 * 7)
    summary = TimingSummary.of(pacer)
    assert summary.ticks == 7 and summary.misses == 2 and summary.skipped == 1
    assert summary.lateness_p50_us == 0.0 and summary.lateness_max_us == pytest.approx(2500.0)


def test_lateness_percentiles_match_numpy() -> None:
    rng = np.random.default_rng(3)
    samples = rng.exponential(200e-6, 5000)
    h = LatenessHistogram()
    for s in samples:
        h.add(float(s))
    for p in (50.0, 99.0):
        assert h.percentile_us(p) == pytest.approx(np.percentile(samples * 1e6, p), abs=1.5)
    assert np.isnan(LatenessHistogram().percentile_us(50.0))


def test_monotonic_clock_never_wakes_early() -> None:
    clock = MonotonicClock(spin_s=0.0003)
    for delay in (0.0, 0.0001, 0.002):
        deadline = clock.now() + delay
        clock.sleep_until(deadline)
        assert clock.now() >= deadline
    with pytest.raises(ConfigError, match=r"loop\.spin_s"):
        MonotonicClock(spin_s=1.0)


class RecordingImpedance(FixedImpedance):
    """A fixed impedance that also keeps what the loop told it (step hooks)."""

    def __init__(self, stiffness_nm_per_rad: float = 30.0, damping_nms_per_rad: float = 2.0):
        super().__init__(stiffness_nm_per_rad, damping_nms_per_rad)
        self.begun: list[int] = []
        self.records: list[StepRecord] = []
        self.gc_during_ticks: set[bool] = set()

    def step(self, state, reference, dt_s):
        self.gc_during_ticks.add(gc.isenabled())
        return super().step(state, reference, dt_s)

    def begin_step(self, index: int) -> None:
        self.begun.append(index)

    def end_step(self, record: StepRecord) -> None:
        self.records.append(record)


def _loop(setup: SimulationSetup, controller=None) -> tuple[RealTimeLoop, list[TelemetryFrame]]:
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        SimPlant(setup),
        controller or FixedImpedance(30.0, 2.0),
        setup,
        clock=ManualClock(),
        publish=frames.append,
        controller_params={"stiffness_nm_per_rad": 30.0},
    )
    return loop, frames


def test_each_tick_publishes_a_frame_and_steps_reach_the_controller(
    setup: SimulationSetup,
) -> None:
    controller = RecordingImpedance()
    loop, frames = _loop(setup, controller)
    n = loop.phase.ticks_per_step
    summary = loop.run(2 * n + 3)
    loop.stop()
    assert summary.ticks == 2 * n + 3 and summary.misses == 0
    assert [f.tick for f in frames[: n + 1]] == [*range(n), 0]
    assert [f.step for f in frames[n - 1 : n + 1]] == [0, 1]
    assert controller.begun == [0, 1, 2]
    assert [r.index for r in controller.records] == [0, 1]
    # The record holds what the loop measured during the step.
    np.testing.assert_array_equal(controller.records[1].q_rad[5], frames[n + 5].q_rad)
    assert np.isnan(frames[0].tau_user_estimate_nm).all()  # no estimator configured
    assert frames[10].t_s == pytest.approx(10 * setup.dt_s)
    assert controller.gc_during_ticks == {False}  # the cyclic collector stays out of ticks
    assert gc.isenabled()  # and is given back after the run


def test_commands_are_validated_in_the_loop(setup: SimulationSetup) -> None:
    loop, frames = _loop(setup)
    assert not loop.handle(Pause()).ok  # idle: nothing to pause
    assert loop.handle(Start()).ok
    loop.run(20)
    assert abs(frames[-1].tau_command_nm[1]) > 0.1
    assert loop.handle(Pause()).ok
    loop.run(5)
    assert all(f.tau_command_nm[1] == 0.0 for f in frames[-5:])  # paused: zero torque
    assert loop.handle(Resume()).ok
    reply = loop.handle(SetControllerParams({"stiffness_nm_per_rad": 900.0}))
    assert not reply.ok and "controller.stiffness_nm_per_rad" in reply.message
    assert loop.controller.stiffness_nm_per_rad[1] == 30.0  # the old one stays
    reply = loop.handle(SetControllerParams({"stiffness_nm_per_rad": 80.0}))
    assert reply.ok and reply.status.controller_params["stiffness_nm_per_rad"] == 80.0
    assert loop.controller.stiffness_nm_per_rad[1] == 80.0
    reply = loop.handle(SetWeights(alpha=1.0, beta=0.1))
    assert not reply.ok and "alpha" in reply.message  # fixed impedance has no cost weights
    assert not loop.handle(SetWeights(alpha=float("nan"), beta=0.1)).ok
    assert loop.handle(GetStatus()).status.tick == 25
    assert loop.handle(Stop()).ok
    assert loop.run(10).ticks == 25  # stopped: no more ticks
    assert not loop.plant.running


def test_a_failing_controller_stops_the_session_not_the_loop(setup: SimulationSetup) -> None:
    class Broken(FixedImpedance):
        def step(self, state, reference, dt_s):
            if state.t_s > 0.05:
                raise ZeroDivisionError("bug")
            return super().step(state, reference, dt_s)

    loop, frames = _loop(setup, Broken(30.0, 2.0))
    loop.run(40)
    loop.stop()
    assert len(frames) == 40
    assert any(e.kind == "controller_error" for e in loop.events)
    assert frames[-1].tau_command_nm.tolist() == [0.0, 0.0, 0.0]


def test_real_clock_run_is_paced(setup: SimulationSetup) -> None:
    # Not a timing assertion: only that a real clock run makes the ticks asked for and
    # does not finish before its last deadline.
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(SimPlant(setup), FixedImpedance(), setup, publish=frames.append)
    loop.start()
    t0 = time.perf_counter()
    summary = loop.run(20)
    loop.stop()
    assert summary.ticks == 20 and len(frames) == 20
    assert time.perf_counter() - t0 >= 19 * setup.dt_s


def test_weights_reach_a_live_mpc_without_losing_what_it_learned(
    setup: SimulationSetup,
) -> None:
    from controller.control.base import make_controller

    mpc = make_controller("mpc", {})
    loop = RealTimeLoop(SimPlant(setup), mpc, setup, clock=ManualClock())
    loop.run(40)
    learned = mpc.stiffness_nm_per_rad.copy()
    reply = loop.handle(SetWeights(alpha=2.0e4, beta=0.5))
    assert reply.ok, reply.message
    assert loop.controller is mpc  # tuned in place (set_parameters), not rebuilt
    assert mpc.params.alpha == 2.0e4 and mpc.params.beta == 0.5
    np.testing.assert_array_equal(mpc.stiffness_nm_per_rad, learned)
    bad = loop.handle(SetWeights(alpha=-1.0, beta=0.5))
    assert not bad.ok and mpc.params.alpha == 2.0e4
    loop.stop()
