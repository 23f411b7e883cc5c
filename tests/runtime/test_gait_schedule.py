"""A live session walks the whole gait cycle on a true clock (``schedule = "gait"``), and the
seed's swing-only runs stay as they were (``schedule = "swing"``).

The loop is the live one (:class:`RealTimeLoop` on the simulated plant, the code a session's
loop process runs), unpaced on a manual clock; the figures are the server's own counters
(:class:`sessions.live_figures.LiveFigures`) fed the packed frames, as the recorder feeds them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.runtime.commands import Pause, Resume
from controller.runtime.loop import RealTimeLoop
from controller.runtime.schedule import GaitSchedule, SwingSchedule, make_schedule
from controller.runtime.sim_plant import SimPlant
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.sim.scenario import Scenario, load_scenario
from controller.sim.simulator import Simulator
from sessions.live_figures import LiveFigures

ROOT = Path(__file__).resolve().parents[2]
CYCLES = 8


def _scenario(speed_kmh: float, schedule: str | None = None, kind: str = "fixed") -> Scenario:
    overrides: dict[str, object] = {"gait": {"speed_kmh": speed_kmh}, "controller": {"kind": kind}}
    if schedule is not None:
        overrides["schedule"] = schedule
    return load_scenario(None, overrides)


def _walk(sc: Scenario, ticks: int) -> tuple[list[TelemetryFrame], LiveFigures]:
    setup = sc.setup
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        SimPlant(setup), sc.make_controller(), setup, clock=ManualClock(), publish=frames.append
    )
    try:
        loop.run(ticks)
    finally:
        loop.stop(finished=True)
    figures = LiveFigures(setup.dt_s, setup.gait.speed_kmh, setup.exoskeleton.active_mask, 250.0)
    for frame in frames:
        figures.take(frame.pack())
    assert not [e for e in loop.events if e.stops], loop.events
    return frames, figures


@pytest.mark.parametrize("speed_kmh", [1.5, 1.9, 2.6, 3.5])
def test_a_live_session_walks_at_the_cadence_of_its_speed(speed_kmh: float) -> None:
    sc = _scenario(speed_kmh)  # the product's default schedule
    setup = sc.setup
    assert setup.schedule == "gait"
    stride_s = setup.gait.stride_time_s
    frames, figures = _walk(sc, CYCLES * setup.ticks_per_cycle)
    t = np.array([f.t_s for f in frames])
    phase = np.array([f.phase for f in frames])
    sub = np.array([f.subphase for f in frames])
    # a cycle lasts the stride time: heel strikes (the phase wraps to 0) one stride apart
    strikes = t[1:][np.diff(phase) < 0.0]
    assert len(strikes) >= CYCLES - 1
    assert np.allclose(np.diff(strikes), stride_s, atol=setup.dt_s), (np.diff(strikes), stride_s)
    # stance and swing in their proportions, marked in the frames
    stance_share = float(np.mean(sub == 0))
    assert stance_share == pytest.approx(setup.gait.toe_off_phase, abs=0.01)
    # the robot is transparent in stance and assists in swing
    tau = np.abs(np.array([f.tau_command_nm for f in frames])).max(axis=1)
    assert tau[sub == 0].max() == 0.0 and tau[sub > 0].max() > 1.0
    fig = figures.snapshot()
    expected = 120.0 / stride_s
    assert fig["walking_time_s"] == pytest.approx(t[-1] + setup.dt_s, abs=1e-3)
    assert fig["cadence_steps_per_min"] == pytest.approx(expected, rel=0.10), (fig, expected)
    assert fig["distance_m"] == pytest.approx(speed_kmh / 3.6 * fig["walking_time_s"], rel=1e-3)
    print(f"\n{speed_kmh} km/h: cadence {fig['cadence_steps_per_min']} (120/T = {expected:.1f})")


def test_the_swing_schedule_is_the_seeds_clock() -> None:
    """The swing-only clock reads the cadence the issue found (about 190 at 1.9 km/h): the
    cadence test above could fail."""
    sc = _scenario(1.9, "swing")
    assert isinstance(make_schedule(sc.setup), SwingSchedule)
    frames, figures = _walk(sc, 2 * CYCLES * sc.setup.ticks_per_step)
    assert all(f.subphase > 0 for f in frames)
    cadence = figures.snapshot()["cadence_steps_per_min"]
    assert cadence == pytest.approx(120.0 / sc.setup.gait.swing_duration_s, rel=0.10)
    assert cadence > 1.5 * 120.0 / sc.setup.gait.stride_time_s


def test_a_swing_is_the_same_in_both_schedules() -> None:
    """The first swing (toe-off on the reference, the same draws) is tick for tick the swing
    of the seed's schedule: stance is added around the seed's swing, not into it."""
    gait, swing = _scenario(1.9, "gait"), _scenario(1.9, "swing")
    assert isinstance(make_schedule(gait.setup), GaitSchedule)
    n = gait.setup.ticks_per_step
    a, _ = _walk(gait, n)
    b, _ = _walk(swing, n)
    assert np.array_equal(np.array([f.q_rad for f in a]), np.array([f.q_rad for f in b]))
    assert np.array_equal(
        np.array([f.tau_command_nm for f in a]), np.array([f.tau_command_nm for f in b])
    )


def test_the_seed_tables_walk_the_swing_schedule_and_the_simulator_ignores_it() -> None:
    for path in sorted((ROOT / "scenarios").glob("seed-table*.toml")):
        assert load_scenario(path).setup.schedule == "swing", path
    gait, swing = _scenario(1.9, "gait"), _scenario(1.9, "swing")
    ra = Simulator(gait.setup, gait.make_controller()).run(3)
    rb = Simulator(swing.setup, swing.make_controller()).run(3)
    assert np.array_equal(ra.q_rad, rb.q_rad)
    # what was simulated (the swings) and what it stands for (whole strides)
    assert ra.simulated_time_s == pytest.approx(3 * gait.setup.ticks_per_step * gait.setup.dt_s)
    assert ra.walking_time_s == pytest.approx(3 * gait.setup.gait.stride_time_s)


def test_stance_follows_the_reference_and_fades_the_heel_strike_error() -> None:
    sc = _scenario(1.9, "gait", kind="transparent")
    setup = sc.setup
    frames, _ = _walk(sc, 2 * setup.ticks_per_cycle)
    n, m = setup.ticks_per_step, setup.stance_ticks
    err = np.degrees(
        np.abs(np.array([f.q_rad - f.q_desired_rad for f in frames[n : n + m]])).max(axis=1)
    )
    assert err[0] > 0.5  # the swing ended off the reference (a transparent robot)
    assert err[-1] < 0.05 * err[0] + 0.1  # faded by toe-off (encoder noise left)
    assert frames[n + m].subphase == 1 and frames[n + m].step == 1  # the next swing


def test_help_resumed_in_stance_ramps_in_from_the_next_toe_off() -> None:
    """The ramp at a Resume counts assisted time: resumed in stance, the next swing starts
    from zero help, not from the share the stance's ticks would have reached."""
    sc = _scenario(1.9, "gait")
    setup = sc.setup
    loop = RealTimeLoop(SimPlant(setup), sc.make_controller(), setup, clock=ManualClock())
    n, cycle = setup.ticks_per_step, setup.ticks_per_cycle
    try:
        loop.run(n + 10)  # into the first stance
        assert loop.handle(Pause()).ok and loop.handle(Resume()).ok
        loop.run(cycle - n - 10)  # the rest of the stance: no rise
        assert loop.assistance_scale == 0.0
        frame = loop.tick()  # toe-off: the ramp's first tick
        assert frame.subphase == 1
        assert 0.0 < loop.assistance_scale <= 2.0 * setup.dt_s / loop.rearm_ramp_s
    finally:
        loop.stop(finished=True)
