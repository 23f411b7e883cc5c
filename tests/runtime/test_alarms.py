"""Alarms by priority (issue 16 point 4): ROM warnings that mean something.

Normal gait never warns; a joint that truly leaves what the patient's reference covers does,
once, with hysteresis; a passive joint warns only near its mechanical limit and never stops
the session. Simulations run through the real-time loop (no pacing) or the simulator directly,
short where the controller does not matter.
"""

from __future__ import annotations

import ast
import math

import numpy as np
import pytest

from controller.model.conventions import JOINTS, clinical_deg_to_model_rad
from controller.model.conventions import model_rad_to_clinical_deg as to_deg
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference
from controller.runtime.alarms import (
    EVENT_KINDS,
    EVENT_PRIORITY,
    EVENT_WORDS,
    SESSION_EVENT_KINDS,
    STOP_KINDS,
)
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import make_plant
from controller.runtime.rom import reference_range_deg
from controller.runtime.safety import SafetyEvent, SafetyLimits, SafetySupervisor
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.sim.scenario import Scenario, build_scenario
from controller.sim.simulator import Simulator
from controller.system.result import SimulationResult
from controller.types import JointState
from tests.paths import REPO

DT = 0.005
WALK_S = 60.0


def scenario(preset: str, exo: str, kind: str, speed_kmh: float = 1.9, **params) -> Scenario:
    return build_scenario(
        {
            "preset": preset,
            "exoskeleton": {"configuration": exo},
            "gait": {"speed_kmh": speed_kmh},
            "controller": {"kind": kind, **params},
        }
    )


def through_loop(sc: Scenario, loop_s: float) -> tuple[list[SafetyEvent], list[TelemetryFrame]]:
    """``loop_s`` seconds of loop time (what a live session's clock shows) through the loop."""
    events: list[SafetyEvent] = []
    frames: list[TelemetryFrame] = []
    plant = make_plant("sim", sc.setup)
    loop = RealTimeLoop(
        plant,
        sc.make_controller(),
        sc.setup,
        clock=ManualClock(),
        publish=frames.append,
        on_event=events.append,
    )
    loop.start()
    try:
        loop.run(math.ceil(loop_s / sc.setup.dt_s))
    finally:
        loop.stop(finished=True)
    return events, frames


# -- normal gait never warns ------------------------------------------------------------------


def replay(result: SimulationResult, supervisor: SafetySupervisor) -> list[SafetyEvent]:
    """The supervisor on every tick of a simulated run: its measurements, commands and
    stiffness. Exact for a run in which it emits nothing: every limit that acts emits."""
    dt = result.setup.dt_s
    q = result.q_measured_rad.reshape(-1, 3)
    qd = result.qd_measured_rad_s.reshape(-1, 3)
    tau = result.tau_command_nm.reshape(-1, 3)
    k_robot = result.robot_stiffness_nm_per_rad.reshape(-1, 3)
    events: list[SafetyEvent] = []
    for k in range(len(q)):
        state = JointState(k * dt, q[k], qd[k])
        events += supervisor.check(k, k * dt, state, tau[k], k_robot[k]).events
    return events


@pytest.mark.parametrize(
    ("exo", "kind"),
    [
        ("knee", "transparent"),
        ("knee", "fixed"),
        ("knee", "mpc"),
        ("knee", "optimal"),
        ("hip", "oscillator"),
        ("full", "fixed"),
    ],
)
def test_a_healthy_patient_walks_60_s_without_a_single_alarm(exo: str, kind: str) -> None:
    """60 s of walking (whole strides, stance included: ``walking_time_s``)."""
    sc = scenario("healthy", exo, kind)
    steps = math.ceil(WALK_S / sc.setup.gait.stride_time_s)
    result = Simulator(sc.setup, sc.make_controller()).run(steps)
    assert result.walking_time_s >= WALK_S
    supervisor = SafetySupervisor.for_gait(
        SafetyLimits(sc.setup.torque_limit_nm), sc.setup.exoskeleton, sc.setup.dt_s, sc.setup.gait
    )
    events = replay(result, supervisor)
    assert [(e.kind, e.joint, round(e.value, 1)) for e in events] == []
    # and the robot did assist (an alarm-free run that gave nothing would prove nothing)
    if kind != "transparent":
        assert np.abs(result.tau_command_nm).max() > 1.0


@pytest.mark.parametrize(("exo", "kind"), [("knee", "mpc"), ("full", "fixed")])
def test_a_healthy_patient_walks_whole_cycles_through_the_loop_without_an_alarm(
    exo: str, kind: str
) -> None:
    """The live clock (``schedule = "gait"``): the stance brings no alarm either."""
    sc = scenario("healthy", exo, kind)
    assert sc.setup.schedule == "gait"
    events, frames = through_loop(sc, 12.0)
    assert [(e.kind, e.joint) for e in events] == []
    assert {f.subphase for f in frames} == {0, 1, 2}


def test_the_normal_reference_itself_never_warns_where_table_1_would() -> None:
    """The Falisse reference crosses seed 002 Table 1 (knee 66 > 60, ankle -18.6 < -15): the
    task's range alone warns on it; the patient's own range does not."""
    gait = GaitReference.from_dataset()
    exo = Exoskeleton.named("full")
    table_only = SafetySupervisor(SafetyLimits(), exo, DT)
    own = SafetySupervisor.for_gait(SafetyLimits(), exo, DT, gait)
    kinds: dict[str, set[str]] = {"table": set(), "own": set()}
    for i, phase in enumerate(np.linspace(0.0, 1.0, 400, endpoint=False)):
        state = JointState(i * DT, clinical_deg_to_model_rad(gait.clinical_deg(phase)), np.zeros(3))
        for name, s in (("table", table_only), ("own", own)):
            kinds[name] |= {e.kind for e in s.check(i, i * DT, state, np.zeros(3)).events}
    assert "rom_warning" in kinds["table"]
    assert kinds["own"] == set() and own.notices == () and own.priority is None


# -- a joint that truly leaves the band warns, once ------------------------------------------


def _measured_walk(preset: str, exo: str, speed_kmh: float, steps: int = 3) -> np.ndarray:
    """(ticks, 3) measured clinical angles of a transparent walk (the simulator directly)."""
    sc = scenario(preset, exo, "transparent", speed_kmh)
    result = Simulator(sc.setup, sc.make_controller()).run(steps)
    return to_deg(result.q_measured_rad.reshape(-1, 3))


def _replay(supervisor: SafetySupervisor, angles_deg: np.ndarray) -> list[SafetyEvent]:
    events: list[SafetyEvent] = []
    for k, q in enumerate(angles_deg):
        state = JointState(k * DT, clinical_deg_to_model_rad(q), np.zeros(3))
        events += supervisor.check(k, k * DT, state, np.zeros(3)).events
    return events


@pytest.mark.parametrize("preset", ["healthy", "moderate", "severe"])
@pytest.mark.parametrize("speed_kmh", [1.0, 1.9, 4.0])
@pytest.mark.parametrize("exo", ["knee", "full"])
def test_leaving_the_reference_band_warns_exactly_where_it_is_left(
    preset: str, speed_kmh: float, exo: str
) -> None:
    """Shift one actuated joint's measured walk out of its band: the warning comes at the
    first tick past the edge; it clears only after ``rom_clear_s`` back inside by
    ``rom_clear_deg`` and comes again only past the edge; shifted to just inside, none."""
    sc = scenario(preset, exo, "transparent", speed_kmh)
    walk = _measured_walk(preset, exo, speed_kmh)
    exoskeleton = sc.setup.exoskeleton
    limits = SafetyLimits()
    clear_ticks = round(limits.rom_clear_s / DT)
    for j in np.flatnonzero(exoskeleton.active_mask):
        s = SafetySupervisor.for_gait(limits, exoskeleton, DT, sc.setup.gait)
        high = float(s.bands.warn_high[j])
        inside = walk.copy()
        inside[:, j] += high - 0.5 - walk[:, j].max()  # peaks 0.5 deg inside the edge
        assert [e for e in _replay(s, inside) if e.joint == JOINTS[j]] == []
        s = SafetySupervisor.for_gait(limits, exoskeleton, DT, sc.setup.gait)
        out = walk.copy()
        out[:, j] += high + 1.0 - walk[:, j].max()  # peaks 1 deg outside, every step
        notices = ("rom_warning", "rom_warning_cleared")  # the fade is another matter
        events = [e for e in _replay(s, out) if e.joint == JOINTS[j] and e.kind in notices]
        kinds = [e.kind for e in events]
        assert kinds == ["rom_warning", "rom_warning_cleared"] * (len(kinds) // 2) + (
            ["rom_warning"] if len(kinds) % 2 else []
        )
        assert events[0].tick == int(np.argmax(out[:, j] > high))
        assert events[0].priority == "low" and events[0].limit == pytest.approx(high)
        for e in events:
            if e.kind == "rom_warning":
                assert out[e.tick, j] > high
            else:  # back inside by rom_clear_deg for rom_clear_s, up to this tick
                held = out[e.tick - clear_ticks + 1 : e.tick + 1, j]
                assert np.all(held <= high - limits.rom_clear_deg)
                assert out[e.tick - clear_ticks, j] > high - limits.rom_clear_deg


def test_the_band_is_the_patients_reference_plus_the_margin() -> None:
    gait = GaitReference.from_dataset("dorschky2019", 3.0)
    ref = reference_range_deg(gait)
    s = SafetySupervisor(
        SafetyLimits(rom_reference_margin_deg=4.0), Exoskeleton.named("full"), DT, ref
    )
    for i, j in enumerate(JOINTS):
        assert (s.bands.warn_low[i], s.bands.warn_high[i]) == pytest.approx(
            (ref[j][0] - 4.0, ref[j][1] + 4.0)
        )
        # never fades inside the warning band, never later than the mechanical limit
        assert s.bands.stop_low[i] <= s.bands.fade_low[i] <= s.bands.warn_low[i]
        assert s.bands.warn_high[i] <= s.bands.fade_high[i] <= s.bands.stop_high[i]


def test_a_real_walk_out_of_the_band_warns_before_help_fades() -> None:
    """Foot-drop on the full exoskeleton, transparent: the actuated ankle truly drops out of
    its band; the warning comes at the first measured tick past it, before any fade/stop."""
    events, frames = through_loop(scenario("foot-drop", "full", "transparent"), 1.0)
    ankle = np.array([to_deg(f.q_rad)[2] for f in frames])
    s = SafetySupervisor.for_gait(
        SafetyLimits(), Exoskeleton.named("full"), DT, GaitReference.from_dataset()
    )
    first = int(np.argmax(ankle < s.bands.warn_low[2]))
    kinds = [(e.kind, e.tick) for e in events if e.joint == "ankle"]
    assert kinds[0] == ("rom_warning", first)
    assert [k for k, _ in kinds].index("rom_warning") < [k for k, _ in kinds].index("rom_fade")


# -- hysteresis ----------------------------------------------------------------------------------


def test_the_warning_clears_only_after_being_back_inside_for_a_while() -> None:
    limits = SafetyLimits(rom_clear_deg=2.0, rom_clear_s=0.5)
    s = SafetySupervisor(
        limits,
        Exoskeleton.named("knee"),
        DT,
        {"hip": (-10, 30), "knee": (10, 60), "ankle": (-20, 10)},
    )
    edge = float(s.bands.warn_high[1])  # 65
    # grazing the edge every 0.2 s for 3 s: one warning, no chatter
    graze = [edge + 0.5 if (k // 20) % 2 else edge - 1.0 for k in range(600)]
    # then back inside, but only by 1 deg (< rom_clear_deg): still standing
    near = [edge - 1.0] * 200
    # then inside by 3 deg: clears after 0.5 s (100 ticks)
    back = [edge - 3.0] * 150
    knee = np.array(graze + near + back)
    angles = np.column_stack([np.full_like(knee, 10.0), knee, np.zeros_like(knee)])
    events = [e for e in _replay(s, angles) if e.joint == "knee"]
    start = len(graze) + len(near)
    assert [(e.kind, e.tick) for e in events] == [
        ("rom_warning", 20),
        ("rom_warning_cleared", start + 99),
    ]
    assert s.notices == () and events[1].priority == "info"


def test_state_stays_ok_under_a_notice_and_a_reset_clears_it() -> None:
    s = SafetySupervisor(
        SafetyLimits(),
        Exoskeleton.named("knee"),
        DT,
        {"hip": (-10, 30), "knee": (10, 60), "ankle": (-20, 10)},
    )
    out = s.check(
        0, 0.0, JointState(0.0, clinical_deg_to_model_rad([0, 66, 0]), np.zeros(3)), [0, -1.0, 0]
    )
    assert [e.kind for e in out.events] == ["rom_warning"]
    assert out.state == "ok" and s.notices == (("rom_warning", "knee"),) and s.priority == "low"
    s.reset(1, DT)
    assert s.notices == () and s.priority is None


# -- passive joints --------------------------------------------------------------------------


def test_a_passive_joint_warns_near_its_mechanical_limit_and_never_stops() -> None:
    gait = GaitReference.from_dataset()
    s = SafetySupervisor.for_gait(SafetyLimits(), Exoskeleton.named("knee"), DT, gait)
    mechanical = -15.0 - 20.0  # Table 1 walking ankle edge minus the stop margin
    seen: list[SafetyEvent] = []
    ankle = [-20.0, -26.0, mechanical + 4.0, mechanical - 1.0, -60.0, -90.0]
    for k, a in enumerate(ankle):
        state = JointState(k * DT, clinical_deg_to_model_rad([10.0, 30.0, a]), np.zeros(3))
        out = s.check(k, k * DT, state, [0.0, -5.0, 0.0])
        seen += out.events
        assert out.state != "stopped" and out.command_nm[1] != 0.0  # the knee keeps its help
    assert [(e.kind, e.tick) for e in seen] == [("rom_warning", 2)]
    assert "mechanical limit" in seen[0].message and "passive ankle" in seen[0].message
    # fast, too: the patient moves it, not the robot
    fast = JointState(0.0, clinical_deg_to_model_rad([10.0, 30.0, -20.0]), np.array([0, 0, -15.0]))
    assert s.check(9, 9 * DT, fast, [0, -5.0, 0]).state != "stopped"


def test_an_actuated_joint_still_stops_at_its_mechanical_limit() -> None:
    gait = GaitReference.from_dataset()
    s = SafetySupervisor.for_gait(SafetyLimits(), Exoskeleton.named("full"), DT, gait)
    out = s.check(
        0, 0.0, JointState(0.0, clinical_deg_to_model_rad([10, 30, -36]), np.zeros(3)), [1, 1, 1]
    )
    stop = next(e for e in out.events if e.kind == "rom_stop")
    assert out.state == "stopped" and stop.priority == "high" and stop.joint == "ankle"
    assert "-35" in stop.message


def test_foot_drop_on_a_knee_exoskeleton_under_mpc_keeps_assisting() -> None:
    """The issue's case: a rom_stop at the passive ankle (-35 deg) at 0.24 s stopped all
    assistance for the rest of the session. Now: a low-priority notice, no stop, and the knee
    gets torque to the end. On the whole gait cycle the stance brings the ankle back onto
    its pattern, so the notice clears there and stands again in the next swing: at most one
    per stride."""
    sc = scenario("foot-drop", "knee", "mpc")
    events, frames = through_loop(sc, 6.0)
    assert [e for e in events if e.stops] == []
    kinds = [(e.kind, e.joint, e.priority) for e in events]
    assert kinds[0] == ("rom_warning", "ankle", "low")
    assert set(kinds) <= {("rom_warning", "ankle", "low"), ("rom_warning_cleared", "ankle", "info")}
    strides = math.ceil(6.0 / sc.setup.gait.stride_time_s)
    assert sum(k[0] == "rom_warning" for k in kinds) <= strides
    assert min(to_deg(f.q_rad)[2] for f in frames) < -35.0  # it did pass the old stop
    late = [abs(f.tau_command_nm[1]) for f in frames if f.t_s > 5.0]
    assert max(late) > 1.0


# -- priorities ---------------------------------------------------------------------------------


def test_every_event_kind_has_a_priority_and_stops_are_high() -> None:
    assert set(EVENT_KINDS) <= set(EVENT_PRIORITY) <= {*EVENT_KINDS, *SESSION_EVENT_KINDS}
    assert EVENT_PRIORITY["loop_died"] == "high"  # the server's: no loop runs the joints
    assert {EVENT_PRIORITY[k] for k in STOP_KINDS} == {"high"}
    assert EVENT_PRIORITY["rom_warning"] == "low" and EVENT_PRIORITY["rom_fade"] == "medium"
    assert EVENT_KINDS[: len(STOP_KINDS) + 6][-1] == "reset"  # appended, indices kept


def test_every_kind_the_supervisor_can_emit_is_in_the_vocabulary_with_words() -> None:
    """The kinds the supervisor's source passes to its emitters (and the stops it is handed
    from outside: a plant error, a controller error, the e-stop) all have a priority, words
    and a sentence, so no event reaches a screen or a report as a bare identifier."""
    source = (REPO / "controller" / "runtime" / "safety.py").read_text()
    emitted: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        if isinstance(func, ast.Attribute) and func.attr in {"_emit", "_trip", "_episode"}:
            arg = node.args[0] if node.args else None
        elif isinstance(func, ast.Name) and func.id == "SafetyEvent":
            arg = node.args[2] if len(node.args) > 2 else None
        else:
            continue
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            emitted.add(arg.value)
    assert {"velocity_limit", "rom_stop", "rom_fade", "torque_limit", "estop", "reset"} <= emitted
    for kind in emitted | set(EVENT_KINDS):
        assert kind in EVENT_PRIORITY, kind
        assert EVENT_WORDS[kind], kind
