"""The safety supervisor, block by block, on hand-made states (model convention)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.model.conventions import clinical_deg_to_model_rad
from controller.model.exoskeleton import Exoskeleton
from controller.runtime.safety import SafetyLimits, SafetySupervisor
from controller.types import JointState

DT = 0.005
KNEE = 1


def state(hip: float = 10.0, knee: float = 30.0, ankle: float = 0.0, qd=(0.0, 0.0, 0.0)):
    """A measurement at clinical angles (deg) and model velocities (rad/s)."""
    return JointState(0.0, clinical_deg_to_model_rad([hip, knee, ankle]), np.array(qd, float))


def supervisor(**limits) -> SafetySupervisor:
    return SafetySupervisor(SafetyLimits(**limits), Exoskeleton.named("knee"), DT)


def test_torque_is_clipped_and_masked_to_active_joints() -> None:
    s = supervisor(torque_limit_nm=20.0, torque_rate_limit_nm_per_s=1e6)
    out = s.check(0, 0.0, state(), [5.0, 35.0, -4.0])
    assert out.command_nm.tolist() == [0.0, 20.0, 0.0]  # hip and ankle are passive
    assert [e.kind for e in out.events] == ["torque_limit"]
    assert out.events[0].joint == "knee" and out.events[0].limit == 20.0
    assert out.state == "warning"
    # The episode is reported once, not every tick; it ends when the torque is back.
    assert s.check(1, DT, state(), [0, 35.0, 0]).events == ()
    assert s.check(2, 2 * DT, state(), [0, 5.0, 0]).state == "ok"
    assert [e.kind for e in s.check(3, 3 * DT, state(), [0, 35.0, 0]).events] == ["torque_limit"]


def test_rate_limit_slows_rises_never_falls() -> None:
    s = supervisor(torque_rate_limit_nm_per_s=1000.0)  # 5 N m per 5 ms tick
    rises = [s.check(k, k * DT, state(), [0, 12.0, 0]).command_nm[KNEE] for k in range(4)]
    assert rises == pytest.approx([5.0, 10.0, 12.0, 12.0])
    assert s.check(4, 4 * DT, state(), [0, 0.0, 0]).command_nm[KNEE] == 0.0  # at once
    # Through zero the new sign grows at the rate limit again.
    assert s.check(5, 5 * DT, state(), [0, -12.0, 0]).command_nm[KNEE] == pytest.approx(-5.0)


def test_stiffness_over_the_limit_scales_the_torque() -> None:
    s = supervisor(stiffness_limit_nm_per_rad=100.0, torque_rate_limit_nm_per_s=1e6)
    out = s.check(0, 0.0, state(), [0, 10.0, 0], stiffness_nm_per_rad=[0, 400.0, 0])
    assert out.command_nm[KNEE] == pytest.approx(2.5)
    assert out.events[0].kind == "stiffness_limit" and out.events[0].value == 400.0


def test_rom_warns_fades_outward_torque_then_stops() -> None:
    # Walking knee range 10-60 deg (seed 002 Table 1); fade from 65, mechanical limit at 75.
    s = supervisor(
        torque_rate_limit_nm_per_s=1e6, rom_warn_margin_deg=5.0, rom_stop_margin_deg=15.0
    )
    flex = -10.0  # model knee torque of -10 N m flexes the knee (clinical +10 N m)
    inside = s.check(0, 0.0, state(knee=55.0), [0, flex, 0])
    assert inside.state == "ok" and inside.command_nm[KNEE] == flex
    warn = s.check(1, DT, state(knee=62.0), [0, flex, 0])
    assert [e.kind for e in warn.events] == ["rom_warning"] and warn.command_nm[KNEE] == flex
    fade = s.check(2, 2 * DT, state(knee=70.0), [0, flex, 0])
    assert "rom_fade" in [e.kind for e in fade.events]
    assert fade.command_nm[KNEE] == pytest.approx(flex * 0.5)  # halfway from 65 to 75
    back = s.check(3, 3 * DT, state(knee=70.0), [0, 8.0, 0])  # extends: pushes back in
    assert back.command_nm[KNEE] == 8.0
    stop = s.check(4, 4 * DT, state(knee=75.5), [0, 8.0, 0])
    assert stop.state == "stopped" and stop.command_nm.tolist() == [0.0, 0.0, 0.0]
    event = next(e for e in stop.events if e.kind == "rom_stop")
    assert event.joint == "knee" and event.value == pytest.approx(75.5) and event.limit == 60.0
    # Latched: back inside the range, still zero torque until a reset.
    assert s.check(5, 5 * DT, state(knee=30.0), [0, 8.0, 0]).command_nm[KNEE] == 0.0
    assert s.reset(6, 6 * DT).kind == "reset"
    assert s.check(7, 7 * DT, state(knee=30.0), [0, 8.0, 0]).command_nm[KNEE] == 8.0


def test_default_margins_let_the_normal_reference_gait_pass_without_fading() -> None:
    """The Falisse reference exceeds Table 1's walking range (knee 66 deg > 60, ankle -18.6 <
    -15): by default that warns, but never fades assistance or stops."""
    from controller.model.gait import GaitReference

    reference = GaitReference.from_dataset()
    s = supervisor(torque_rate_limit_nm_per_s=1e6)
    kinds = set()
    for i, phase in enumerate(np.linspace(0.0, 1.0, 200, endpoint=False)):
        hip, knee, ankle = reference.clinical_deg(phase)
        out = s.check(i, i * DT, state(hip=hip, knee=knee, ankle=ankle), [0, -5.0, 0])
        kinds |= {e.kind for e in out.events}
        assert out.state != "stopped" and out.command_nm[KNEE] == -5.0
    assert "rom_warning" in kinds and "rom_fade" not in kinds


def test_velocity_non_finite_and_stale_measurements_stop() -> None:
    s = supervisor()
    out = s.check(0, 0.0, state(qd=(0.0, -12.0, 0.0)), [0, 1.0, 0])
    assert out.state == "stopped" and out.events[0].kind == "velocity_limit"
    s = supervisor()
    out = s.check(0, 0.0, state(ankle=math.nan), [0, 1.0, 0])
    assert out.events[0].kind == "non_finite" and out.events[0].joint == "ankle"
    s = supervisor()
    out = s.check(0, 0.0, state(), [0, math.inf, 0])
    assert out.events[0].kind == "non_finite" and out.command_nm[KNEE] == 0.0
    s = supervisor(stale_ticks=2)
    held = [s.check(k, k * DT, None, [0, 3.0, 0]) for k in range(3)]
    assert [o.state for o in held] == ["ok", "ok", "stopped"]  # two tolerated, the third stops
    assert held[2].events[0].kind == "stale_measurement"
    assert held[2].events[0].value == pytest.approx(3 * DT * 1e3)  # ms without a reading


def test_staleness_is_a_duration_the_same_at_every_rate() -> None:
    # 50 ms without a measurement stops, whether that is 10 ticks at 200 Hz or 50 at 1 kHz.
    for rate in (200.0, 1000.0):
        dt = 1.0 / rate
        s = SafetySupervisor(SafetyLimits(stale_ms=50.0), Exoskeleton.named("knee"), dt)
        s.check(0, 0.0, state(), [0, 1.0, 0])
        states = [s.check(k, k * dt, None, [0, 1.0, 0]).state for k in range(1, round(0.06 * rate))]
        first = states.index("stopped") + 1  # ticks without a reading when it stopped
        assert first * dt > 0.050 and (first - 1) * dt <= 0.050 + 1e-9, rate


def test_a_late_tick_is_not_a_stale_measurement() -> None:
    # The loop's clock jumps 200 ms (the host stalled), but the reading came: no stop.
    s = SafetySupervisor(SafetyLimits(), Exoskeleton.named("knee"), DT)
    s.check(0, 0.0, state(), [0, 1.0, 0])
    out = s.check(1, DT, state(), [0, 1.0, 0], now_s=0.2)
    assert out.state == "ok"
    # A reading missing after such a stall is a real gap: it stops, and says how long.
    out = s.check(2, 2 * DT, None, [0, 1.0, 0], now_s=0.3)
    assert out.state == "stopped" and out.events[0].message == (
        "no sensor reading for 100 ms (limit 50 ms)"
    )


def test_estop_is_immediate_and_latched() -> None:
    s = supervisor(torque_rate_limit_nm_per_s=1e6)
    assert s.check(0, 0.0, state(), [0, 9.0, 0]).command_nm[KNEE] == 9.0
    event = s.estop(1, DT)
    assert event.kind == "estop" and event.stops and event.t_s == DT
    out = s.check(1, DT, state(), [0, 9.0, 0])
    assert out.state == "estop" and out.command_nm[KNEE] == 0.0
    assert s.check(2, 2 * DT, state(), [0, 9.0, 0]).command_nm[KNEE] == 0.0
    s.reset(3, 3 * DT)
    assert s.check(3, 3 * DT, state(), [0, 9.0, 0]).state == "ok"


def test_limits_are_validated() -> None:
    with pytest.raises(ConfigError, match=r"safety\.rom_stop_margin_deg"):
        SafetyLimits(rom_warn_margin_deg=10.0, rom_stop_margin_deg=5.0)
    with pytest.raises(ConfigError, match="task = 'running'"):
        SafetyLimits(task="running")
    with pytest.raises(ConfigError, match=r"safety\.rom_deg\.elbow"):
        SafetyLimits(rom_deg={"elbow": (0, 90)})
    assert SafetyLimits(task="stair-ascent").rom["knee"] == (10.0, 95.0)
