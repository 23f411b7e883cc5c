"""The compiled prediction rollout against an independent Python rollout, and its optimiser."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import approx_fprime, minimize

from controller.control.rollout import (
    constant_stiffness_cost_and_gradient,
    projected_gradient_descent,
    rollout_cost,
)
from controller.model.conventions import OFFSET_RAD
from controller.sim.simulator import SimulatedLeg, SimulationSetup

DT, SUB = 0.005, 2
ACTIVE = np.array([False, True, False])
PASSIVE_K = np.array([1.0, 0.0, 2.0])
PASSIVE_B = np.array([0.1, 0.0, 0.1])
ALPHA = np.array([0.0, 1.5e4, 0.0])
BETA = np.array([0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def problem():
    leg = SimulatedLeg(SimulationSetup())
    refs = leg.references[30:41]
    q_ref = np.array([r.q_rad for r in refs])
    x0 = np.concatenate([refs[0].q_rad + np.array([0.02, 0.1, -0.05]), refs[0].qd_rad_s])
    user_tau = np.array([4.0, -3.0, 0.5])
    return leg.model, q_ref, x0, user_tau


def python_rollout(model, q_ref, x0, stiffness, damping, user_tau):
    """Eq. 6.1-6.3 step by step through LegModel: the oracle for the compiled kernel."""
    q, qd = x0[:3].copy(), x0[3:].copy()
    h = DT / SUB
    track = effort = 0.0
    n = len(q_ref) - 1
    for j in range(n):
        tau_a = stiffness * (q_ref[j] - q) - damping * qd
        for _ in range(SUB):
            tau = tau_a + user_tau - PASSIVE_K * (q - OFFSET_RAD) - PASSIVE_B * qd
            qd = qd + h * model.forward_dynamics(q, qd, tau)
            q = q + h * qd
        e = q_ref[j + 1] - q
        u = stiffness * e - damping * qd
        track += float(ALPHA @ e**2)
        effort += float(BETA @ u**2)
    return track + effort


def test_kernel_matches_the_python_rollout(problem) -> None:
    model, q_ref, x0, user_tau = problem
    n = len(q_ref) - 1
    stiffness = np.array([0.0, 45.0, 0.0])
    damping = np.array([0.0, 2.0, 0.0])
    cost, track, effort = rollout_cost(
        model.constants, x0, q_ref, np.tile(stiffness, (n, 1)), np.tile(damping, (n, 1)),
        PASSIVE_K, PASSIVE_B, OFFSET_RAD, np.zeros((n, 3)), np.zeros((n, 3)), user_tau,
        ALPHA, BETA, DT, SUB,
    )  # fmt: skip
    assert cost == pytest.approx(
        python_rollout(model, q_ref, x0, stiffness, damping, user_tau), rel=1e-10
    )
    assert cost == pytest.approx(track + effort)


def test_compiled_gradient_matches_scipy_finite_difference_of_the_python_rollout(problem) -> None:
    model, q_ref, x0, user_tau = problem
    damping = np.array([0.0, 2.0, 0.0])
    for k in (5.0, 40.0, 120.0):
        stiffness = np.array([0.0, k, 0.0])
        *_, grad = constant_stiffness_cost_and_gradient(
            model.constants, x0, q_ref, stiffness, ACTIVE, damping, PASSIVE_K, PASSIVE_B,
            OFFSET_RAD, user_tau, ALPHA, BETA, DT, SUB, 0.01,
        )  # fmt: skip
        oracle = approx_fprime(
            [k],
            lambda x: python_rollout(
                model, q_ref, x0, np.array([0.0, x[0], 0.0]), damping, user_tau
            ),
            1e-4,
        )[0]
        assert grad[1] == pytest.approx(oracle, rel=1e-4, abs=1e-6)
        assert grad[0] == grad[2] == 0.0  # inactive joints are not optimised


def test_stiffer_robot_trades_error_for_torque(problem) -> None:
    model, q_ref, x0, user_tau = problem
    parts = []
    for k in (0.0, 30.0, 90.0):
        out = constant_stiffness_cost_and_gradient(
            model.constants, x0, q_ref, np.array([0.0, k, 0.0]), ACTIVE, np.zeros(3), PASSIVE_K,
            PASSIVE_B, OFFSET_RAD, user_tau, ALPHA, BETA, DT, SUB, 0.01,
        )  # fmt: skip
        parts.append((out[1], out[2]))
    tracking, effort = zip(*parts, strict=True)
    assert tracking[0] > tracking[1] > tracking[2]
    assert effort[0] < effort[1] < effort[2]


def test_projected_gradient_reaches_scipy_cost_within_bounds(problem) -> None:
    model, q_ref, x0, user_tau = problem
    damping = np.array([0.0, 2.0, 0.0])
    common = (ACTIVE, damping, PASSIVE_K, PASSIVE_B, OFFSET_RAD, user_tau, ALPHA, BETA, DT, SUB)
    k_opt, cost, *_ = projected_gradient_descent(
        model.constants, x0, q_ref, np.array([0.0, 30.0, 0.0]), 150.0, *common, 2.0, 50, 0.01
    )
    ref = minimize(
        lambda x: constant_stiffness_cost_and_gradient(
            model.constants, x0, q_ref, np.array([0.0, x[0], 0.0]), *common, 0.01
        )[0],
        [30.0],
        bounds=[(0.0, 150.0)],
        method="L-BFGS-B",
    )
    assert cost == pytest.approx(ref.fun, rel=0.01)
    assert 0.0 <= k_opt[1] <= 150.0 and k_opt[0] == k_opt[2] == 0.0
    # A tight bound is respected.
    k_low, *_ = projected_gradient_descent(
        model.constants, x0, q_ref, np.array([0.0, 1.0, 0.0]), 2.0, *common, 2.0, 50, 0.01
    )
    assert k_low[1] <= 2.0


def test_carried_sines_follow_the_angles_along_a_fast_swing(problem) -> None:
    # The rollout carries sin/cos of the joint angles by the addition theorems instead of
    # calling libm at every sub-step: along 400 steps (the small-angle series and, for a fast
    # step, libm) the dynamics stay those of the angle form to rounding.
    from controller.model.dynamics import (
        forward_dynamics_terms,
        forward_dynamics_trig,
        rotate_trig,
        trig_of,
    )

    model = problem[0]
    rng = np.random.default_rng(2)
    q = np.array([-1.4, 0.3, 1.6])
    sc = trig_of(*q)
    for step in range(400):
        d = rng.normal(0.0, 0.3 if step % 50 == 0 else 0.02, 3)  # now and then > 0.1 rad
        q += d
        sc = rotate_trig(sc, *d)
        w, t = rng.normal(0.0, 3.0, 3), rng.normal(0.0, 20.0, 3)
        exact = np.array(forward_dynamics_terms(model.constants, *q, *w, *t))
        carried = np.array(forward_dynamics_trig(model.constants, sc, *w, *t))
        np.testing.assert_allclose(carried, exact, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(sc, trig_of(*q), atol=1e-13)


def _random_mpc_problem(model, q_ref, x0, rng):
    n = len(q_ref) - 1
    active = rng.random(3) < 0.6
    active[rng.integers(3)] = True
    return dict(
        k=model.constants,
        x0=x0 + np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.5, 3)]),
        q_ref=q_ref,
        stiffness0=np.where(active, rng.uniform(0.0, 150.0, 3), 0.0),
        stiffness_max=150.0,
        active=active,
        robot_b=np.where(active, rng.uniform(0.0, 4.0), 0.0),
        passive_k=PASSIVE_K,
        passive_b=PASSIVE_B,
        passive_rest=OFFSET_RAD,
        user_tau=rng.normal(0.0, 5.0, 3),
        alpha=np.where(active, 10 ** rng.uniform(3, 5), 0.0),
        beta=np.where(active, 10 ** rng.uniform(-1, 1), 0.0),
        dt=DT,
        substeps=SUB,
        learning_rate=2.0,
        iterations=10,
        delta=0.01,
        effort_mode=int(rng.integers(2)),
        tolerance_rad=float(rng.uniform(0.0, 0.15)),
        user_k=rng.uniform(0.0, 100.0, (n, 3)),
        user_b=rng.uniform(0.0, 5.0, (n, 3)),
    )


def test_the_one_call_solve_is_the_kernels_composed(problem) -> None:
    # mpc_solve = the explanation's term gradients + the projected descent + the rate limit
    # and the impedance law, which StiffnessMPC.step ran as separate calls before.
    from controller.control.rollout import cost_term_gradients, mpc_solve

    model, q_ref, x0, _ = problem
    rng = np.random.default_rng(7)
    limited_seen = 0
    for _ in range(40):
        pr = _random_mpc_problem(model, q_ref, x0, rng)
        max_change = float(rng.choice([0.5, 1e9]))
        q_desired = q_ref[0] + rng.normal(0.0, 0.01, 3)
        out = np.zeros((6, 3))
        cost, track, effort = mpc_solve(*pr.values(), max_change, q_desired, out)
        args = list(pr.values())
        optimum, c_ref, t_ref, e_ref = projected_gradient_descent(*args)
        g_track, g_effort = cost_term_gradients(*args[:4], *args[5:15], *args[17:])
        s0, act = pr["stiffness0"], pr["active"]
        change = np.clip(optimum - s0, -max_change, max_change)
        new = np.where(act, s0 + change, 0.0)
        tau = np.where(act, new * (q_desired - pr["x0"][:3]) - pr["robot_b"] * pr["x0"][3:], 0.0)
        limited = (np.abs(optimum - s0) > max_change) & act
        limited_seen += int(limited.any())
        np.testing.assert_allclose(out[0], new, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[1], tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[2], change, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out[3] > 0.0, limited)
        np.testing.assert_allclose(out[4], np.where(act, g_track, 0.0), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(out[5], np.where(act, g_effort, 0.0), rtol=1e-12, atol=1e-9)
        assert (cost, track, effort) == pytest.approx((c_ref, t_ref, e_ref), rel=1e-12)
    assert 0 < limited_seen < 40  # both sides of the rate limit were exercised


def test_the_descent_reaches_lbfgsb_optimum_on_random_problems(problem) -> None:
    # The projected Newton descent against L-BFGS-B on the same cost and gradient, from the
    # same start: never worse than 1e-9 relative, over convex and non-convex problems (seed
    # cost with damping), one to three actuated joints, optima inside and on the bounds.
    model, q_ref, x0, _ = problem
    rng = np.random.default_rng(11)
    gaps, on_bound = [], 0
    for _ in range(30):
        pr = _random_mpc_problem(model, q_ref, x0, rng)
        args = list(pr.values())
        optimum, cost, *_ = projected_gradient_descent(*args)
        active = np.flatnonzero(pr["active"])

        def fun(x, pr=pr, active=active):
            full = np.zeros(3)
            full[active] = x
            c, *_, g = constant_stiffness_cost_and_gradient(
                pr["k"], pr["x0"], pr["q_ref"], full, pr["active"], pr["robot_b"],
                pr["passive_k"], pr["passive_b"], pr["passive_rest"], pr["user_tau"],
                pr["alpha"], pr["beta"], pr["dt"], pr["substeps"], pr["delta"],
                pr["effort_mode"], pr["tolerance_rad"], pr["user_k"], pr["user_b"],
            )  # fmt: skip
            return c, g[active]

        ref = minimize(
            fun, pr["stiffness0"][active], jac=True, method="L-BFGS-B",
            bounds=[(0.0, pr["stiffness_max"])] * len(active),
        )  # fmt: skip
        gaps.append(cost / ref.fun - 1.0)
        on_bound += int(np.any((optimum[active] <= 0.0) | (optimum[active] >= 150.0)))
        assert np.all((optimum >= 0.0) & (optimum <= 150.0))
    assert max(gaps) < 1e-9, gaps
    assert 0 < on_bound < 30  # both kinds of optimum were exercised
