"""Phase-based hip assistance: the seed's study (eqs. 30-36) and the `oscillator` controller."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controller.control.base import make_controller
from controller.control.hip_assist import (
    SEED_C_A_NM,
    SEED_D_A_NM,
    OscillatorController,
    hip_assistance,
    hip_torque_fourier_nm,
    hip_torque_model_nm,
    hip_trajectory,
)
from controller.errors import ConfigError
from controller.model.anthropometry import Subject
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import GaitReference
from controller.sim.scenario import load_scenario
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup
from controller.types import JointState


def test_hip_trajectory_derivatives_are_those_of_eq_30() -> None:
    t = np.linspace(0.0, 1.0, 20001)
    theta, rate, acc = hip_trajectory(t)
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(theta, dt)[1:-1], rate[1:-1], atol=1e-5)
    assert np.allclose(np.gradient(rate, dt)[1:-1], acc[1:-1], atol=1e-3)
    cycle = t[:-1]  # one whole period, the end point left out
    assert theta[:-1].mean() == pytest.approx(0.12268, abs=1e-9)  # eq. (30)'s constant term
    assert hip_torque_fourier_nm(cycle).mean() == pytest.approx(2.194, abs=1e-9)  # eq. (31)
    # Eq. (35) at rest at θ = 0: only the offset remains.
    assert float(hip_torque_model_nm(np.zeros(1), np.zeros(1), np.zeros(1))[0]) == -13.0


@pytest.mark.parametrize("torque", ["model", "fourier"])
@pytest.mark.parametrize("centered", [True, False])
def test_assistance_lowers_peak_and_rms_human_torque(torque: str, centered: bool) -> None:
    """Seed Fig. 13 with c_a = 0.1144, d_a = 9.0665, ω = 2π: both measures must fall, by at
    least 10 % (measured: model 64.8 -> 55.8 N m peak, 36.3 -> 30.1 N m RMS, centred)."""
    result = hip_assistance(torque=torque, centered=centered)
    s = result.summary()
    assert s["with"]["peak_nm"] < 0.9 * s["without"]["peak_nm"]
    assert s["with"]["rms_nm"] < 0.9 * s["without"]["rms_nm"]
    assert np.max(np.abs(result.assist_nm)) <= math.hypot(SEED_C_A_NM, SEED_D_A_NM) + 1e-12
    # The human torque is what is left: E_hip - τ_a, sample by sample.
    assert np.allclose(result.with_nm, result.without_nm - result.assist_nm)


def test_assistance_with_the_wrong_sign_makes_it_worse_and_bad_values_are_refused() -> None:
    s = hip_assistance(c_a_nm=-SEED_C_A_NM, d_a_nm=-SEED_D_A_NM).summary()
    assert s["with"]["peak_nm"] > s["without"]["peak_nm"]
    with pytest.raises(ConfigError, match=r"d_a_nm = 500.*-100 to 100"):
        hip_assistance(d_a_nm=500.0)
    with pytest.raises(ConfigError, match="model, fourier"):
        hip_assistance(torque="winter")


def _state(hip_clinical_rad: float, rate: float) -> JointState:
    return JointState(
        0.0, np.array([hip_clinical_rad - math.pi / 2, 0.0, 0.0]), np.array([rate, 0.1, 0.2])
    )


def test_controller_applies_the_phase_forcing_on_the_clinical_hip_only() -> None:
    ctrl = OscillatorController(c_a_nm=1.0, d_a_nm=9.0, omega_rad_s=4.0, hip_center_deg=10.0)
    ref = GaitReference.from_dataset().sample(0.7)
    center = math.radians(10.0)
    for hip, rate in ((0.5, 0.0), (-0.2, 1.5), (0.1, -2.0)):
        tau = ctrl.step(_state(hip, rate), ref, 0.005)
        about = hip - center
        expected = (1.0 * rate + 9.0 * 4.0 * about) / math.hypot(rate, 4.0 * about)
        assert tau[0] == pytest.approx(expected)
        assert tau[1] == tau[2] == 0.0


def test_controller_reads_the_cadence_from_the_reference_phase_rate() -> None:
    gait = GaitReference.from_dataset(stride_time_s=1.6)
    ctrl = OscillatorController()
    dt = 0.005
    for k in range(3):
        ctrl.step(_state(0.1, 0.5), gait.sample(0.7 + k * dt / 1.6), dt)
    assert ctrl.omega_rad_s == pytest.approx(2 * math.pi / 1.6, rel=1e-9)


def test_controller_parameters_are_validated_with_the_field_name() -> None:
    with pytest.raises(ConfigError, match=r"controller\.c_a_nm = 1000.*-100 to 100"):
        OscillatorController(c_a_nm=1000.0)
    with pytest.raises(ConfigError, match=r"controller\.omega_rad_s.*0.5 to 30"):
        make_controller("oscillator", {"omega_rad_s": 0.0})
    with pytest.raises(ConfigError, match=r"controller\.redesign_eta_nm"):
        make_controller("oscillator", {"redesign_eta_nm": -1.0})
    with pytest.raises(ConfigError, match="not a parameter"):
        make_controller("oscillator", {"stiffness_nm_per_rad": 30.0})


def _hip_setup(seed: int = 4) -> SimulationSetup:
    return SimulationSetup(
        subject=Subject(),
        exoskeleton=Exoskeleton.named("hip"),
        gait=GaitReference.from_dataset(),
        patient=Patient.from_preset("moderate"),
        seed=seed,
    )


def test_oscillator_kind_runs_in_the_simulator_and_relieves_the_patients_hip() -> None:
    """Closed loop, hip exoskeleton, active moderate patient: the assistance takes part of the
    hip torque the patient needs (same seed, same patient draws)."""
    setup = _hip_setup()
    steps = 4
    free = Simulator(setup, make_controller("transparent")).run(steps)
    assisted = Simulator(setup, make_controller("oscillator")).run(steps)
    robust = Simulator(setup, make_controller("oscillator", {"redesign_eta_nm": 3.0})).run(steps)
    for run in (assisted, robust):
        assert np.all(np.isfinite(run.tau_command_nm))
        assert np.all(run.tau_command_nm[..., 1:] == 0.0)  # only the hip is driven
    bound = math.hypot(SEED_C_A_NM, SEED_D_A_NM)
    assert np.max(np.abs(assisted.tau_command_nm[..., 0])) <= bound + 1e-9
    assert np.max(np.abs(robust.tau_command_nm[..., 0])) <= bound + 3.0 + 1e-9

    def user_rms(run) -> float:
        return float(np.sqrt(np.mean(run.tau_user_nm[..., 0] ** 2)))

    assert user_rms(assisted) < 0.9 * user_rms(free)

    def hip_error_rms(run) -> float:
        return float(np.sqrt(np.mean((run.q_rad[..., 0] - run.q_desired_rad[None, :, 0]) ** 2)))

    # The redesign pulls the orbit toward the reference's radius: it tracks better.
    assert hip_error_rms(robust) < hip_error_rms(assisted)


def test_scenario_file_builds_the_oscillator_with_si_named_parameters(tmp_path: Path) -> None:
    path = tmp_path / "hip.toml"
    path.write_text(
        'steps = 2\n[exoskeleton]\nconfiguration = "hip"\n'
        '[controller]\nkind = "oscillator"\nc_a_nm = 0.5\nd_a_nm = 6.0\nomega_rad_s = 3.7\n'
        "redesign_eta_nm = 1.0\n"
    )
    scenario = load_scenario(path)
    ctrl = scenario.make_controller()
    assert isinstance(ctrl, OscillatorController) and ctrl.omega_rad_s == 3.7
    path.write_text('[controller]\nkind = "oscillator"\nd_a_nm = 250\n')
    with pytest.raises(ConfigError, match=r"controller\.d_a_nm"):
        load_scenario(path)
