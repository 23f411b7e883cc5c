"""The simulator: integration accuracy, the seed's §7.1 shape, determinism, safety of the torque path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.control.base import FixedImpedance, Transparent
from controller.model.exoskeleton import Exoskeleton, PassiveJoint
from controller.model.gait import ReferenceSample
from controller.sim.metrics import joint_metrics
from controller.sim.simulator import Simulator
from controller.system.actuator import SeaParameters, SeriesElasticActuator
from controller.system.leg import ControllerOutputError
from controller.system.patient import Participation, Patient
from controller.system.setup import Sensors, SimulationSetup
from controller.types import JointState


def run(controller=None, steps: int = 3, **setup) -> object:
    return Simulator(SimulationSetup(**setup), controller or FixedImpedance(30.0, 2.0)).run(steps)


def knee_metrics(result) -> object:
    return joint_metrics(
        result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm
    )["knee"]


def test_rk4_agrees_with_solve_ivp() -> None:
    """Four RK4 sub-steps per 5 ms tick against adaptive RK45 at rtol 1e-8, same noise draws."""
    rk4 = run(steps=2, seed=5)
    ref = run(steps=2, seed=5, integrator="scipy")
    err_deg = np.rad2deg(np.abs(rk4.q_rad - ref.q_rad)).max()
    assert err_deg < 0.05
    # A single sub-step is visibly worse: the comparison can tell integrators apart.
    coarse = run(steps=2, seed=5, substeps=1)
    assert np.rad2deg(np.abs(coarse.q_rad - ref.q_rad)).max() > err_deg


@pytest.mark.parametrize("participation", ["active", "passive"])
def test_stiff_robot_tracks_better_than_soft_robot(participation: str) -> None:
    """Seed 002 §7.1 / Table 10: fixed K = 80 tracks better than K = 20 (knee actuated)."""
    patient = Patient.from_preset("healthy", participation)
    stiff = knee_metrics(run(FixedImpedance(80.0, 0.0), steps=15, patient=patient, seed=1))
    soft = knee_metrics(run(FixedImpedance(20.0, 0.0), steps=15, patient=patient, seed=1))
    assert stiff.e_rms_deg < soft.e_rms_deg
    assert stiff.tau_robot_rms_nm > soft.tau_robot_rms_nm


def test_passive_patient_with_soft_robot_deviates_most() -> None:
    results = {}
    for participation in ("active", "passive"):
        for k in (80.0, 20.0):
            patient = Patient.from_preset("healthy", participation)
            r = run(FixedImpedance(k, 0.0), steps=15, patient=patient, seed=1)
            results[(participation, k)] = knee_metrics(r)
    worst = max(results, key=lambda key: results[key].e_rms_deg)
    assert worst == ("passive", 20.0)
    # A passive patient needs more robot torque at the same stiffness (Table 10: 6.77 vs 3.87).
    assert results[("passive", 80.0)].tau_robot_rms_nm > results[("active", 80.0)].tau_robot_rms_nm


def test_same_seed_same_run_other_seed_other_draws() -> None:
    a = run(steps=3, seed=9)
    b = run(steps=3, seed=9)
    c = run(steps=3, seed=10)
    np.testing.assert_array_equal(a.q_rad, b.q_rad)
    np.testing.assert_array_equal(a.patient_stiffness_nm_per_rad, b.patient_stiffness_nm_per_rad)
    assert not np.allclose(a.patient_stiffness_nm_per_rad, c.patient_stiffness_nm_per_rad)


def test_patient_draws_stay_in_the_preset_ranges_and_passive_zeroes_actuated_joints() -> None:
    result = run(steps=25, seed=3, patient=Patient.from_preset("severe"))
    k = result.patient_stiffness_nm_per_rad  # (steps, joint, sub-phase)
    knee_phase1 = k[:, 1, 0]
    assert knee_phase1.min() >= 60.0 and knee_phase1.max() <= 80.0
    assert knee_phase1.std() > 1.0  # drawn anew each step, not fixed
    passive = run(steps=5, seed=3, patient=Patient.from_preset("severe", Participation.PASSIVE))
    kp = passive.patient_stiffness_nm_per_rad
    assert np.all(kp[:, 1, :] == 0.0)  # knee: actuated by the default exoskeleton
    assert np.all(kp[:, 0, :] >= 50.0)  # hip: passive joint, the patient keeps control
    assert np.all(passive.patient_damping_nms_per_rad[:, 1, :] == 0.5)  # relaxed tissue
    assert np.all(passive.patient_damping_nms_per_rad[:, 0, :] == 10.0)  # hip keeps its own


def test_robot_torque_only_at_active_joints_and_springs_at_passive_ones() -> None:
    exo = Exoskeleton.named(
        "knee", passive=PassiveJoint(stiffness_nm_per_rad=3.0, damping_nms_per_rad=0.5)
    )
    result = run(FixedImpedance(80.0, 2.0), steps=2, exoskeleton=exo)
    assert np.all(result.tau_command_nm[..., [0, 2]] == 0.0)
    # Passive joints: exactly the spring and damper about the clinical zero.
    from controller.model.conventions import OFFSET_RAD

    expected = -3.0 * (result.q_rad - OFFSET_RAD) - 0.5 * result.qd_rad_s
    np.testing.assert_allclose(result.tau_robot_nm[..., 0], expected[..., 0], atol=1e-9)
    np.testing.assert_allclose(result.tau_robot_nm[..., 2], expected[..., 2], atol=1e-9)
    assert np.abs(result.tau_robot_nm[..., 1]).max() > 1.0
    # Hip-only configuration: knee and ankle absent, no torque there at all.
    hip_only = run(FixedImpedance(80.0, 2.0), steps=2, exoskeleton=Exoskeleton.named("hip"))
    assert np.all(hip_only.tau_robot_nm[..., 1:] == 0.0)


def test_transparent_robot_applies_no_torque() -> None:
    result = run(Transparent(), steps=2)
    assert np.all(result.tau_robot_nm[..., 1] == 0.0)


def test_torque_limit_clips_and_counts() -> None:
    result = run(FixedImpedance(500.0, 0.0), steps=2, torque_limit_nm=5.0)
    assert np.abs(result.tau_command_nm).max() <= 5.0 + 1e-12
    assert result.saturated_ticks > 0


class _BrokenController(Transparent):
    kind = "broken"

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> np.ndarray:
        return np.array([0.0, math.nan, 0.0]) if state.t_s > 1.2 else np.zeros(3)


def test_non_finite_torque_stops_the_run() -> None:
    with pytest.raises(ControllerOutputError, match="broken"):
        run(_BrokenController(), steps=2)


class _Recorder(Transparent):
    """Keeps what the controller was shown, to check it never sees the hidden truth."""

    kind = "recorder"

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> np.ndarray:
        self.seen.append(state.q_rad)
        return np.zeros(3)


def test_controller_sees_noisy_measurements_not_the_truth() -> None:
    rec = _Recorder()
    result = Simulator(SimulationSetup(sensors=Sensors(angle_noise_std_deg=0.5), seed=4), rec).run(
        2
    )
    seen = np.array(rec.seen).reshape(result.q_rad.shape)
    np.testing.assert_array_equal(seen, result.q_measured_rad)
    noise_deg = np.rad2deg(seen - result.q_rad).std()
    assert 0.4 < noise_deg < 0.6
    clean = _Recorder()
    r0 = Simulator(SimulationSetup(sensors=Sensors(angle_noise_std_deg=0.0)), clean).run(1)
    np.testing.assert_array_equal(np.array(clean.seen), r0.q_rad[0])


def _sea_step_response(command_nm: float, duration_s: float = 0.3) -> np.ndarray:
    """Knee spring torque after a torque step, joint held still (Euler at 0.1 ms)."""
    sea = SeriesElasticActuator(np.array([False, True, False]), SeaParameters(bandwidth_hz=20.0))
    q = np.zeros(3)
    x = sea.initial_state(q, q)
    cmd = np.array([0.0, command_nm, 0.0])
    dt, torques = 1e-4, []
    for _ in range(round(duration_s / dt)):
        dx, tau = sea.derivative(x, q, q, cmd)
        x = x + dt * dx
        torques.append(tau[1])
    return np.array(torques)


def test_sea_torque_loop_has_finite_bandwidth_and_no_steady_error() -> None:
    dt = 1e-4
    small = _sea_step_response(2.0)
    assert small[-1] == pytest.approx(2.0, rel=1e-3)
    assert small[20] < 1.0  # after 2 ms the spring has not caught up: finite bandwidth
    t90 = np.argmax(small > 1.8) * dt
    assert 0.005 < t90 < 0.03  # a ~20 Hz loop (damping 0.7) reaches 90 % in about 20 ms
    # A large step saturates the motor (60 N m) and is slower, relative to its size.
    large = _sea_step_response(10.0)
    assert large[-1] == pytest.approx(10.0, rel=1e-3)
    assert np.argmax(large > 9.0) * dt > t90


def test_rsea_session_tracks_close_to_the_ideal_source() -> None:
    ideal = knee_metrics(run(FixedImpedance(60.0, 2.0), steps=4, seed=2))
    sea = knee_metrics(run(FixedImpedance(60.0, 2.0), steps=4, seed=2, actuator="rsea"))
    assert sea.e_rms_deg == pytest.approx(ideal.e_rms_deg, rel=0.25)
    assert sea.e_rms_deg != ideal.e_rms_deg
