"""Stiffness MPC: the seed's Table 10 shape, live parameter changes, rate limit, explanation."""

from __future__ import annotations

import numpy as np
import pytest

from controller.control.base import FixedImpedance, make_controller
from controller.control.mpc import StiffnessMPC
from controller.errors import ConfigError
from controller.model.exoskeleton import Exoskeleton
from controller.sim.metrics import joint_metrics
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup

STEPS = 30


def knee_run(controller, participation: str, steps: int = STEPS, seed: int = 1):
    setup = SimulationSetup(patient=Patient.from_preset("healthy", participation), seed=seed)
    result = Simulator(setup, controller).run(steps)
    m = joint_metrics(result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm)
    return m["knee"], result


@pytest.fixture(scope="module")
def table_10() -> dict:
    """Seed 002 Table 10 trials in simulation (damping zero, as the seed's fixed trials)."""
    runs = {}
    for participation in ("active", "passive"):
        for name, make in (
            ("mpc", lambda: StiffnessMPC(damping_nms_per_rad=0.0)),
            ("k80", lambda: FixedImpedance(80.0, 0.0)),
            ("k20", lambda: FixedImpedance(20.0, 0.0)),
        ):
            runs[(name, participation)] = knee_run(make(), participation)
    return runs


@pytest.mark.parametrize("participation", ["active", "passive"])
def test_adaptive_stiffness_tracks_between_the_fixed_ones(
    table_10: dict, participation: str
) -> None:
    e = {name: table_10[(name, participation)][0].e_rms_deg for name in ("mpc", "k80", "k20")}
    assert e["k80"] < e["mpc"] < e["k20"]


def test_passive_patient_gets_a_stiffer_robot_and_more_torque(table_10: dict) -> None:
    (m_act, r_act), (m_pas, r_pas) = table_10[("mpc", "active")], table_10[("mpc", "passive")]
    k_act = r_act.robot_stiffness_nm_per_rad[..., 1]
    k_pas = r_pas.robot_stiffness_nm_per_rad[..., 1]
    assert k_pas[-1, -1] > k_act[-1, -1]  # final stiffness
    assert k_pas[-10:].mean() > k_act[-10:].mean()
    assert m_pas.tau_robot_rms_nm > m_act.tau_robot_rms_nm
    # Only the knee is actuated: the MPC never gives the hip or ankle a stiffness.
    assert np.all(r_act.robot_stiffness_nm_per_rad[..., [0, 2]] == 0.0)


def test_stiffness_never_jumps() -> None:
    rate = 100.0
    mpc = StiffnessMPC(stiffness_rate_limit_nm_per_rad_s=rate, stiffness_nm_per_rad=10.0)
    _, result = knee_run(mpc, "passive", steps=3)
    k = result.robot_stiffness_nm_per_rad[..., 1].ravel()
    assert np.abs(np.diff(k)).max() <= rate * 0.005 + 1e-9
    assert k.max() > 10.0  # it did move


def test_explanation_says_why_stiffness_moved() -> None:
    mpc = StiffnessMPC()
    knee_run(mpc, "passive", steps=1)
    why = mpc.explanation
    assert why is not None
    assert why.tracking_cost > 0.0 and why.effort_cost > 0.0
    assert why.stiffness_change_sign.shape == (3,) and why.stiffness_change_sign[0] == 0
    assert np.all(np.isfinite(why.patient_torque_estimate_nm))


def test_live_parameter_changes_are_validated_as_a_whole() -> None:
    mpc = StiffnessMPC()
    knee_run(mpc, "active", steps=1)
    before = mpc.params
    changed = mpc.set_parameters(alpha=2.0e4, horizon=5, learning_rate=1.0)
    assert (changed.alpha, changed.horizon) == (2.0e4, 5) and mpc.params is changed
    for bad, field in (
        ({"alpha": -1.0}, "controller.alpha"),
        ({"beta": float("nan")}, "controller.beta"),
        ({"stiffness_max_nm_per_rad": 0.0}, "controller.stiffness_max_nm_per_rad"),
        ({"horizon": 0}, "controller.horizon"),
        ({"alpha": 3.0e4, "horizon": 0}, "controller.horizon"),  # one bad value refuses all
        ({"gain": 3.0}, "controller.gain"),
    ):
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            mpc.set_parameters(**bad)
        assert mpc.params is changed  # the old values stay in force
    assert before.alpha != changed.alpha
    # Lowering K_max clamps the stiffness in force at once.
    mpc.set_parameters(stiffness_max_nm_per_rad=5.0)
    assert mpc.stiffness_nm_per_rad.max() <= 5.0
    # The controller keeps working with the new horizon.
    setup = SimulationSetup(seed=4)
    Simulator(setup, mpc).run(1)


def test_mpc_runs_on_three_joints_and_from_a_scenario() -> None:
    setup = SimulationSetup(
        exoskeleton=Exoskeleton.named("full"), patient=Patient.from_preset("severe"), seed=2
    )
    mpc = make_controller("mpc", {"alpha": 1.5e4, "stiffness_max_nm_per_rad": 120.0})
    result = Simulator(setup, mpc).run(3)
    k = result.robot_stiffness_nm_per_rad
    assert np.all(k >= 0.0) and np.all(k <= 120.0)
    assert np.all(k[-1, -1] > 0.0)
    with pytest.raises(ConfigError, match=r"controller\.stiffness_nm_per_rad"):
        StiffnessMPC(stiffness_nm_per_rad=200.0, stiffness_max_nm_per_rad=150.0)


@pytest.mark.parametrize("cost", ["assist", "seed"])
def test_casadi_baseline_solves_the_mpcs_own_problem(cost: str) -> None:
    # bench tick's CasADi baseline must be the same problem: the same cost at any stiffness,
    # and its optimum no better than ours (the projected descent reaches it).
    pytest.importorskip("casadi")
    from controller.bench.casadi_mpc import CasadiStiffnessProblem
    from controller.bench.tick import _TimedMPC
    from controller.control.rollout import (
        H_ROBOT_B,
        H_ROBOT_K,
        J_DAMPING,
        N_OUT,
        mpc_solve,
        rollout_cost,
    )

    exo = Exoskeleton.named("hip-knee")
    setup = SimulationSetup(exoskeleton=exo, patient=Patient.from_preset("moderate"), seed=2)
    mpc = _TimedMPC(cost=cost)
    Simulator(setup, mpc).run(3)
    casadi = CasadiStiffnessProblem(mpc.problems[0])
    rng = np.random.default_rng(0)
    gaps = []
    for problem in mpc.problems[::40]:
        stiffness = np.where(exo.active_mask, rng.uniform(0.0, 150.0, 3), 0.0)
        problem.horizon[H_ROBOT_K] = stiffness
        problem.horizon[H_ROBOT_B] = problem.joint[J_DAMPING]
        ours = rollout_cost(problem)[0]
        assert casadi.cost(stiffness, problem) == pytest.approx(ours, rel=1e-9)
        _, theirs = casadi.solve(problem)
        best, _, _ = mpc_solve(problem, np.zeros((N_OUT, 3)))  # J: the optimum's
        gaps.append(best / theirs - 1.0)
    # the descent stops after 10 iterations: within 5 % of the solver's optimum on every tick
    assert len(gaps) >= 5 and max(gaps) < 5e-2 and np.median(gaps) < 1e-3, gaps
