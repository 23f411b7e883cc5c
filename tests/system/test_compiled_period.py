"""The compiled control period (controller.system.kernels) against the Python reference path."""

from __future__ import annotations

import numpy as np
import pytest

from controller.model.exoskeleton import Exoskeleton, PassiveJoint
from controller.system.actuator import SeaParameters
from controller.system.leg import SimulatedLeg
from controller.system.patient import Participation, Patient
from controller.system.setup import SimulationSetup


def _walk(setup: SimulationSetup, compiled: bool, steps: int) -> dict[str, np.ndarray]:
    """Whole swing phases under a random (seeded) command, some of it beyond the limit."""
    leg = SimulatedLeg(setup, compiled=compiled)
    commands = np.random.default_rng(setup.seed + 100)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "meas", "robot", "act", "user")}
    saturated = 0
    for step in range(steps):
        leg.start_step(step)
        while not leg.step_done:
            out["meas"].append(leg.measure().qd_rad_s)
            truth = leg.apply(commands.normal(0.0, 0.6 * setup.torque_limit_nm, 3))
            saturated += truth.saturated
            out["x"].append(leg._x.copy())
            out["robot"].append(truth.tau_robot_nm)
            out["act"].append(truth.tau_actuator_nm)
            out["user"].append(truth.tau_user_nm)
    result = {k: np.array(v) for k, v in out.items()}
    result["saturated"] = np.array([saturated])
    return result


CASES = [
    SimulationSetup(seed=0),
    SimulationSetup(seed=1, actuator="rsea", control_rate_hz=1000.0),
    SimulationSetup(
        seed=2,
        exoskeleton=Exoskeleton.named(
            "knee", passive=PassiveJoint(stiffness_nm_per_rad=4.0, damping_nms_per_rad=0.7)
        ),
        patient=Patient.from_preset("severe", Participation.PASSIVE),
        actuator="rsea",
        sea=SeaParameters(bandwidth_hz=8.0, motor_torque_limit_nm=15.0),
    ),
    SimulationSetup(
        seed=3, exoskeleton=Exoskeleton.named("full"), patient=Patient.from_preset("foot-drop")
    ),
    SimulationSetup(
        seed=4,
        exoskeleton=Exoskeleton.named("hip-knee"),
        patient=Patient.from_preset("healthy"),
        control_rate_hz=500.0,
        substeps=2,
        torque_limit_nm=10.0,
    ),
    SimulationSetup(
        seed=5, exoskeleton=Exoskeleton.named("knee-ankle"), actuator="rsea", substeps=7
    ),
]


@pytest.mark.parametrize("setup", CASES, ids=lambda s: f"seed{s.seed}")
def test_compiled_period_equals_the_python_reference(setup: SimulationSetup) -> None:
    compiled = _walk(setup, True, steps=2)
    python = _walk(setup, False, steps=2)
    assert compiled["x"].shape[0] == 2 * setup.ticks_per_step
    for name, ref in python.items():
        np.testing.assert_allclose(compiled[name], ref, rtol=1e-12, atol=0.0, err_msg=name)
    # The runs are not trivial: the leg moved, torque reached it, the limit was hit.
    assert np.ptp(python["x"][:, 1]) > 0.1
    assert np.abs(python["act"]).max() > 1.0
    assert python["saturated"][0] > 0


def test_the_scipy_integrator_runs_the_python_path() -> None:
    assert not SimulatedLeg(SimulationSetup(integrator="scipy")).compiled
    assert SimulatedLeg(SimulationSetup()).compiled
