"""The compiled prediction rollout against an independent Python rollout, and the MPC's solve."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import approx_fprime, minimize

from controller.control.rollout import (
    H_ROBOT_B,
    H_ROBOT_K,
    J_ACTIVE,
    J_DAMPING,
    J_Q_DESIRED,
    J_STIFFNESS0,
    N_OUT,
    OUT_CHANGE,
    OUT_EFFORT_GRADIENT,
    OUT_RATE_LIMITED,
    OUT_STIFFNESS,
    OUT_TORQUE,
    OUT_TRACKING_GRADIENT,
    S_DELTA,
    S_MAX_CHANGE,
    S_STIFFNESS_MAX,
    RolloutProblem,
    constant_stiffness_cost_and_gradient,
    mpc_solve,
    rollout_cost,
    rollout_problem,
)
from controller.model.conventions import OFFSET_RAD
from controller.system.setup import SimulationSetup

DT, SUB = 0.005, 2
ACTIVE = np.array([False, True, False])
PASSIVE_K = np.array([1.0, 0.0, 2.0])
PASSIVE_B = np.array([0.1, 0.0, 0.1])
ALPHA = np.array([0.0, 1.5e4, 0.0])
BETA = np.array([0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def problem():
    setup = SimulationSetup()
    refs = setup.reference_grid().references[30:41]
    q_ref = np.array([r.q_rad for r in refs])
    x0 = np.concatenate([refs[0].q_rad + np.array([0.02, 0.1, -0.05]), refs[0].qd_rad_s])
    user_tau = np.array([4.0, -3.0, 0.5])
    return setup.leg_model(), q_ref, x0, user_tau


def _problem(model, q_ref, x0, **values) -> RolloutProblem:
    """The fixture's problem with this module's weights and passive joints."""
    kw = dict(
        dt_s=DT, substeps=SUB, alpha=ALPHA, beta=BETA, passive_k=PASSIVE_K,
        passive_b=PASSIVE_B, passive_rest=OFFSET_RAD, x0=x0, q_ref=q_ref,
    )  # fmt: skip
    return rollout_problem(model.constants, len(q_ref) - 1, **(kw | values))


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
    stiffness = np.array([0.0, 45.0, 0.0])
    damping = np.array([0.0, 2.0, 0.0])
    pr = _problem(model, q_ref, x0, robot_k=stiffness, robot_b=damping, user_tau=user_tau)
    cost, track, effort = rollout_cost(pr)
    assert cost == pytest.approx(
        python_rollout(model, q_ref, x0, stiffness, damping, user_tau), rel=1e-10
    )
    assert cost == pytest.approx(track + effort)


def test_compiled_gradient_matches_scipy_finite_difference_of_the_python_rollout(problem) -> None:
    model, q_ref, x0, user_tau = problem
    damping = np.array([0.0, 2.0, 0.0])
    pr = _problem(model, q_ref, x0, active=ACTIVE, damping=damping, user_tau=user_tau)
    for k in (5.0, 40.0, 120.0):
        *_, grad = constant_stiffness_cost_and_gradient(pr, np.array([0.0, k, 0.0]))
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
    pr = _problem(model, q_ref, x0, active=ACTIVE, user_tau=user_tau)
    for k in (0.0, 30.0, 90.0):
        out = constant_stiffness_cost_and_gradient(pr, np.array([0.0, k, 0.0]))
        parts.append((out[1], out[2]))
    tracking, effort = zip(*parts, strict=True)
    assert tracking[0] > tracking[1] > tracking[2]
    assert effort[0] < effort[1] < effort[2]


def test_the_solve_reaches_scipy_cost_within_bounds(problem) -> None:
    model, q_ref, x0, user_tau = problem
    pr = _problem(
        model, q_ref, x0, active=ACTIVE, damping=np.array([0.0, 2.0, 0.0]), user_tau=user_tau,
        stiffness0=np.array([0.0, 30.0, 0.0]), stiffness_max=150.0, learning_rate=2.0,
        iterations=50,
    )  # fmt: skip
    out = np.zeros((N_OUT, 3))
    cost, *_ = mpc_solve(pr, out)
    k_opt = out[OUT_STIFFNESS].copy()
    ref = minimize(
        lambda x: constant_stiffness_cost_and_gradient(pr, np.array([0.0, x[0], 0.0]))[0],
        [30.0],
        bounds=[(0.0, 150.0)],
        method="L-BFGS-B",
    )
    assert cost == pytest.approx(ref.fun, rel=0.01)
    assert 0.0 <= k_opt[1] <= 150.0 and k_opt[0] == k_opt[2] == 0.0
    # A tight bound is respected.
    pr.joint[J_STIFFNESS0] = [0.0, 1.0, 0.0]
    pr.scalar[S_STIFFNESS_MAX] = 2.0
    mpc_solve(pr, out)
    assert out[OUT_STIFFNESS, 1] <= 2.0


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


def _random_mpc_problem(model, q_ref, x0, rng) -> RolloutProblem:
    n = len(q_ref) - 1
    active = rng.random(3) < 0.6
    active[rng.integers(3)] = True
    return rollout_problem(
        model.constants,
        n,
        x0=x0 + np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.5, 3)]),
        q_ref=q_ref,
        stiffness0=np.where(active, rng.uniform(0.0, 150.0, 3), 0.0),
        stiffness_max=150.0,
        active=active,
        damping=np.where(active, rng.uniform(0.0, 4.0), 0.0),
        passive_k=PASSIVE_K,
        passive_b=PASSIVE_B,
        passive_rest=OFFSET_RAD,
        user_tau=rng.normal(0.0, 5.0, 3),
        alpha=np.where(active, 10 ** rng.uniform(3, 5), 0.0),
        beta=np.where(active, 10 ** rng.uniform(-1, 1), 0.0),
        dt_s=DT,
        substeps=SUB,
        learning_rate=2.0,
        iterations=10,
        delta=0.01,
        effort_mode=int(rng.integers(2)),
        tolerance_rad=float(rng.uniform(0.0, 0.15)),
        user_k=rng.uniform(0.0, 100.0, (n, 3)),
        user_b=rng.uniform(0.0, 5.0, (n, 3)),
    )


def _term_gradients(pr: RolloutProblem) -> tuple[np.ndarray, np.ndarray]:
    """d(tracking)/dK and d(effort)/dK at the warm start, from the rollout alone: a step up by
    delta, down to max(K - delta, 0) (a stiffness the robot can have), the others held."""
    stiffness, delta = pr.joint[J_STIFFNESS0].copy(), pr.scalar[S_DELTA]
    active = pr.joint[J_ACTIVE] > 0.0
    g_track, g_effort = np.zeros(3), np.zeros(3)
    pr.horizon[H_ROBOT_B] = pr.joint[J_DAMPING]
    for i in np.flatnonzero(active):
        parts = []
        for value in (stiffness[i] + delta, max(stiffness[i] - delta, 0.0)):
            pr.horizon[H_ROBOT_K] = np.where(active, stiffness, 0.0)
            pr.horizon[H_ROBOT_K, :, i] = value
            parts.append(rollout_cost(pr, True)[1:])
        step = stiffness[i] + delta - max(stiffness[i] - delta, 0.0)
        g_track[i] = (parts[0][0] - parts[1][0]) / step
        g_effort[i] = (parts[0][1] - parts[1][1]) / step
    return g_track, g_effort


def test_the_solve_rate_limits_its_optimum_and_explains_it(problem) -> None:
    # One compiled call: the explanation's term gradients at the warm start, the descent, the
    # rate limit towards its optimum and the impedance law at the new stiffness.
    model, q_ref, x0, _ = problem
    rng = np.random.default_rng(7)
    limited_seen = 0
    for _ in range(40):
        pr = _random_mpc_problem(model, q_ref, x0, rng)
        max_change = float(rng.choice([0.5, 1e9]))
        pr.joint[J_Q_DESIRED] = q_ref[0] + rng.normal(0.0, 0.01, 3)
        free = np.zeros((N_OUT, 3))
        c_ref, t_ref, e_ref = mpc_solve(pr, free)  # no rate limit: the optimum itself
        optimum = free[OUT_STIFFNESS]
        pr.scalar[S_MAX_CHANGE] = max_change
        out = np.zeros((N_OUT, 3))
        cost, track, effort = mpc_solve(pr, out)
        s0, act, b = pr.joint[J_STIFFNESS0], pr.joint[J_ACTIVE] > 0.0, pr.joint[J_DAMPING]
        change = np.clip(optimum - s0, -max_change, max_change)
        new = np.where(act, s0 + change, 0.0)
        tau = np.where(act, new * (pr.joint[J_Q_DESIRED] - pr.x0[:3]) - b * pr.x0[3:], 0.0)
        limited = (np.abs(optimum - s0) > max_change) & act
        limited_seen += int(limited.any())
        g_track, g_effort = _term_gradients(pr)
        np.testing.assert_allclose(out[OUT_STIFFNESS], new, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[OUT_TORQUE], tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[OUT_CHANGE], change, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out[OUT_RATE_LIMITED] > 0.0, limited)
        np.testing.assert_allclose(out[OUT_TRACKING_GRADIENT], g_track, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(out[OUT_EFFORT_GRADIENT], g_effort, rtol=1e-12, atol=1e-9)
        assert (cost, track, effort) == (c_ref, t_ref, e_ref)  # J is the optimum's
    assert 0 < limited_seen < 40  # both sides of the rate limit were exercised


def test_the_descent_reaches_lbfgsb_optimum_on_random_problems(problem) -> None:
    # The projected Newton descent against L-BFGS-B on the same cost and gradient, from the
    # same start: never worse than 1e-9 relative, over convex and non-convex problems (seed
    # cost with damping), one to three actuated joints, optima inside and on the bounds.
    model, q_ref, x0, _ = problem
    rng = np.random.default_rng(11)
    gaps, on_bound = [], 0
    out = np.zeros((N_OUT, 3))
    for _ in range(30):
        pr = _random_mpc_problem(model, q_ref, x0, rng)
        cost, *_ = mpc_solve(pr, out)
        optimum = out[OUT_STIFFNESS].copy()
        active = np.flatnonzero(pr.joint[J_ACTIVE])

        def fun(x, pr=pr, active=active):
            full = np.zeros(3)
            full[active] = x
            c, *_, g = constant_stiffness_cost_and_gradient(pr, full)
            return c, g[active]

        ref = minimize(
            fun, pr.joint[J_STIFFNESS0][active], jac=True, method="L-BFGS-B",
            bounds=[(0.0, pr.scalar[S_STIFFNESS_MAX])] * len(active),
        )  # fmt: skip
        gaps.append(cost / ref.fun - 1.0)
        on_bound += int(np.any((optimum[active] <= 0.0) | (optimum[active] >= 150.0)))
        assert np.all((optimum >= 0.0) & (optimum <= 150.0))
    assert max(gaps) < 1e-9, gaps
    assert 0 < on_bound < 30  # both kinds of optimum were exercised
