"""Compiled prediction rollouts of the swing leg, the inner loop of the optimisers.

Both assist-as-needed controllers predict the leg with the model (seed 002 eq. 6.1) under the
robot's impedance law (6.2) and score the prediction with the teacher-student cost

    J = sum_j [ q~(j)^T Q q~(j) + tau_a(j)^T R tau_a(j) ]          (6.3; 4.32 as a time mean)

with diagonal ``Q`` (weights ``alpha``) and ``R`` (``beta``). The MPC predicts 10 ticks with
the current patient-torque estimate held; the per-step optimum predicts a whole swing with the
patient's estimated impedance. One kernel serves both: the robot torque is computed at each
tick and held (as the drive does), the patient torque and the passive springs act at every
sub-step, and the leg advances by semi-implicit Euler sub-steps (symplectic, stable for the
stiffness range of the product at 1.25 ms sub-steps).

The gradient with respect to the robot stiffness is a central finite difference evaluated
inside compiled code: 2n + 1 rollouts for n actuated joints cost a few microseconds.

Two effort terms (``effort_mode``):

* :data:`EFFORT_TOTAL` (the seed's eq. 6.3 literally): ``beta (K q~ - B q')^2``, the whole
  robot torque. With damping ``B > 0`` this term is *lowest* at ``K = B q' / q~``, the
  stiffness whose spring torque cancels the damper's: the smaller the error, the stiffer that
  is. A patient who tracks well is then pushed towards a stiff robot, the opposite of
  assist-as-needed (the product's default 2 N m s/rad made an active patient 141 N m/rad and
  a passive one 37).
* :data:`EFFORT_ASSIST` (the product's default): ``beta K^2 (q~^2 + tol^2)``, the robot's
  spring torque ``K q~`` alone (the damper is the therapist's setting, not the optimiser's
  choice, so it acts in the prediction but is not charged), plus the stiffness priced at an
  error tolerance ``tol``. The effort now rises with ``K`` whatever the damping, and without
  ``tol`` both terms scale with the error squared, so the optimum would depend on the shape
  of the predicted error but not on its size; with ``tol``, a larger error earns a stiffer
  robot (``K* ~ q~^2 / (q~^2 + tol^2)``, all else equal).
* :data:`EFFORT_ASSIST_AND_DAMPER`: as :data:`EFFORT_ASSIST` plus ``beta (B q')^2`` charged
  on its own, for an optimiser that chooses the damping too (neither part can then be made
  cheaper by the other cancelling it).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from controller.model.dynamics import (
    forward_dynamics_terms,
    forward_dynamics_trig,
    rotate_trig,
    trig_of,
)

Vector = NDArray[np.float64]

EFFORT_TOTAL = 0
EFFORT_ASSIST = 1
EFFORT_ASSIST_AND_DAMPER = 2


@njit(cache=True)
def rollout_cost(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    robot_k: NDArray[np.float64],
    robot_b: NDArray[np.float64],
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    user_k: NDArray[np.float64],
    user_b: NDArray[np.float64],
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    effort_mode: int = EFFORT_TOTAL,
    tolerance_rad: float = 0.0,
    carry_trig: bool = False,
) -> tuple[float, float, float]:
    """Predict ``q_ref.shape[0] - 1`` ticks from ``x0 = [q, q']``; returns (J, sum of alpha
    terms, sum of beta terms).

    Args:
        k: leg constants (:attr:`controller.model.dynamics.LegModel.constants`).
        q_ref: (N + 1, 3) reference at ticks 0..N (model angles, rad).
        robot_k: (N, 3) robot stiffness applied during ticks 0..N-1 (zero at joints it lacks).
        robot_b: (N, 3) robot damping per tick.
        passive_k, passive_b, passive_rest: springs/dampers of passive joints about their rest.
        user_k, user_b: (N, 3) patient impedance per tick (zeros when ``user_tau`` is used).
        user_tau: (3,) patient torque held over the horizon (an estimate), added to the law.
        alpha, beta: (3,) weights of squared error (1/rad^2) and squared torque (1/(N m)^2).
        dt: tick, s; substeps: integration sub-steps per tick.
        effort_mode: :data:`EFFORT_TOTAL`, :data:`EFFORT_ASSIST` or
            :data:`EFFORT_ASSIST_AND_DAMPER` (module docstring).
        tolerance_rad: the error tolerance ``tol`` of the assist modes (rad).
        carry_trig: carry the sines and cosines of the angles along the rollout by the
            addition theorems (:func:`~controller.model.dynamics.rotate_trig`) instead of
            calling libm at every sub-step: the same prediction to about 1e-13, in half the
            time. The MPC's kernels carry them; the default keeps the libm form bit for bit
            (the per-step optimum's L-BFGS-B over a whole swing is sensitive to the last bits).

    The cost sums ticks 1..N: the error the chosen stiffness leads to and the torque the
    robot would apply there, as in eq. 6.3.
    """
    n = robot_k.shape[0]
    h = dt / substeps
    q0, q1, q2 = x0[0], x0[1], x0[2]
    w0, w1, w2 = x0[3], x0[4], x0[5]
    sc = trig_of(q0, q1, q2) if carry_trig else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    track = 0.0
    effort = 0.0
    for j in range(n):
        # Robot torque for this tick, from the state at its start (zero-order hold).
        ta0 = robot_k[j, 0] * (q_ref[j, 0] - q0) - robot_b[j, 0] * w0
        ta1 = robot_k[j, 1] * (q_ref[j, 1] - q1) - robot_b[j, 1] * w1
        ta2 = robot_k[j, 2] * (q_ref[j, 2] - q2) - robot_b[j, 2] * w2
        for _ in range(substeps):
            t0 = ta0 + user_tau[0] - passive_k[0] * (q0 - passive_rest[0]) - passive_b[0] * w0
            t1 = ta1 + user_tau[1] - passive_k[1] * (q1 - passive_rest[1]) - passive_b[1] * w1
            t2 = ta2 + user_tau[2] - passive_k[2] * (q2 - passive_rest[2]) - passive_b[2] * w2
            t0 += user_k[j, 0] * (q_ref[j, 0] - q0) - user_b[j, 0] * w0
            t1 += user_k[j, 1] * (q_ref[j, 1] - q1) - user_b[j, 1] * w1
            t2 += user_k[j, 2] * (q_ref[j, 2] - q2) - user_b[j, 2] * w2
            if carry_trig:
                a0, a1, a2 = forward_dynamics_trig(k, sc, w0, w1, w2, t0, t1, t2)
            else:
                a0, a1, a2 = forward_dynamics_terms(k, q0, q1, q2, w0, w1, w2, t0, t1, t2)
            w0 += h * a0
            w1 += h * a1
            w2 += h * a2
            q0 += h * w0
            q1 += h * w1
            q2 += h * w2
            if carry_trig:
                sc = rotate_trig(sc, h * w0, h * w1, h * w2)
        # Score tick j + 1 with the stiffness in force there (the last one held at the end).
        jn = j + 1 if j + 1 < n else n - 1
        e0 = q_ref[j + 1, 0] - q0
        e1 = q_ref[j + 1, 1] - q1
        e2 = q_ref[j + 1, 2] - q2
        s0 = robot_k[jn, 0] * e0  # the spring part of the impedance law
        s1 = robot_k[jn, 1] * e1
        s2 = robot_k[jn, 2] * e2
        d0 = robot_b[jn, 0] * w0  # the damper part
        d1 = robot_b[jn, 1] * w1
        d2 = robot_b[jn, 2] * w2
        track += alpha[0] * e0 * e0 + alpha[1] * e1 * e1 + alpha[2] * e2 * e2
        if effort_mode == EFFORT_TOTAL:
            effort += beta[0] * (s0 - d0) ** 2 + beta[1] * (s1 - d1) ** 2 + beta[2] * (s2 - d2) ** 2
        else:
            tol2 = tolerance_rad * tolerance_rad
            effort += beta[0] * (s0 * s0 + tol2 * robot_k[jn, 0] ** 2)
            effort += beta[1] * (s1 * s1 + tol2 * robot_k[jn, 1] ** 2)
            effort += beta[2] * (s2 * s2 + tol2 * robot_k[jn, 2] ** 2)
            if effort_mode == EFFORT_ASSIST_AND_DAMPER:
                effort += beta[0] * d0 * d0 + beta[1] * d1 * d1 + beta[2] * d2 * d2
    return track + effort, track, effort


@njit(cache=True)
def _impedance_arrays(
    n: int,
    stiffness: Vector,
    active: NDArray[np.bool_],
    robot_b: Vector,
    user_k: NDArray[np.float64] | None,
    user_b: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(robot K, robot B, patient K, patient B), each (n, 3), for a stiffness held over
    ``n`` ticks (zero at joints not ``active``; a missing patient impedance is zero)."""
    robot_k = np.empty((n, 3))
    damping = np.empty((n, 3))
    if user_k is None or user_b is None:
        uk = np.zeros((n, 3))
        ub = np.zeros((n, 3))
    else:
        uk = user_k
        ub = user_b
    for j in range(n):
        for i in range(3):
            robot_k[j, i] = stiffness[i] if active[i] else 0.0
            damping[j, i] = robot_b[i]
    return robot_k, damping, uk, ub


@njit(cache=True)
def _set_joint(robot_k: NDArray[np.float64], i: int, value: float) -> None:
    """Hold joint ``i``'s stiffness at ``value`` over the whole horizon."""
    for j in range(robot_k.shape[0]):
        robot_k[j, i] = value


@njit(cache=True)
def _central_gradient(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    active: NDArray[np.bool_],
    robot_k: NDArray[np.float64],
    damping: NDArray[np.float64],
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    uk: NDArray[np.float64],
    ub: NDArray[np.float64],
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    delta: float,
    effort_mode: int,
    tolerance_rad: float,
) -> Vector:
    """dJ/dK (3,) by central differences of ``delta`` about ``stiffness`` (``robot_k`` holds
    it on entry and on return); zero at joints not ``active``."""
    grad = np.zeros(3)
    for i in range(3):
        if not active[i]:
            continue
        _set_joint(robot_k, i, stiffness[i] + delta)
        up = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )[0]  # fmt: skip
        _set_joint(robot_k, i, stiffness[i] - delta)
        down = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )[0]  # fmt: skip
        _set_joint(robot_k, i, stiffness[i])
        grad[i] = (up - down) / (2.0 * delta)
    return grad


@njit(cache=True)
def constant_stiffness_cost_and_gradient(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    active: NDArray[np.bool_],
    robot_b: Vector,
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    delta: float,
    effort_mode: int = EFFORT_TOTAL,
    tolerance_rad: float = 0.0,
    user_k: NDArray[np.float64] | None = None,
    user_b: NDArray[np.float64] | None = None,
) -> tuple[float, float, float, Vector]:
    """J and dJ/dK for a stiffness held over the horizon (one value per joint; the MPC).

    ``user_k``, ``user_b`` (N, 3): the patient's impedance about the reference along the
    horizon, acting on top of ``user_tau`` (None: the held torque alone, as the seed).

    Returns (J, tracking part, effort part, gradient (3,) — zero at joints not ``active``).
    """
    robot_k, damping, uk, ub = _impedance_arrays(
        q_ref.shape[0] - 1, stiffness, active, robot_b, user_k, user_b
    )
    cost, track, effort = rollout_cost(
        k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
    )  # fmt: skip
    grad = _central_gradient(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    return cost, track, effort, grad


@njit(cache=True)
def cost_term_gradients(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    active: NDArray[np.bool_],
    robot_b: Vector,
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    delta: float,
    effort_mode: int = EFFORT_TOTAL,
    tolerance_rad: float = 0.0,
    user_k: NDArray[np.float64] | None = None,
    user_b: NDArray[np.float64] | None = None,
) -> tuple[Vector, Vector]:
    """d(tracking part)/dK and d(effort part)/dK, each (3,), at a held stiffness.

    What the MPC's explanation reads: a negative tracking gradient pushes the stiffness up (a
    stiffer robot would cut the predicted error), a positive effort gradient pushes it down.
    """
    robot_k, damping, uk, ub = _impedance_arrays(
        q_ref.shape[0] - 1, stiffness, active, robot_b, user_k, user_b
    )
    g_track, g_effort, _ = _term_gradients(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    return g_track, g_effort


@njit(cache=True)
def _term_gradients(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    active: NDArray[np.bool_],
    robot_k: NDArray[np.float64],
    damping: NDArray[np.float64],
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    uk: NDArray[np.float64],
    ub: NDArray[np.float64],
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    delta: float,
    effort_mode: int,
    tolerance_rad: float,
) -> tuple[Vector, Vector, Vector]:
    """(d tracking/dK, d effort/dK, dJ/dK) at ``stiffness`` (held in ``robot_k``).

    The term gradients step down to ``max(K - delta, 0)`` (a stiffness the robot can have);
    dJ/dK is :func:`_central_gradient`'s, whose rollouts are the same ones where
    ``K >= delta``, so they are shared (the MPC's tick needs both).
    """
    g_track = np.zeros(3)
    g_effort = np.zeros(3)
    grad = np.zeros(3)
    for i in range(3):
        if not active[i]:
            continue
        _set_joint(robot_k, i, stiffness[i] + delta)
        up, t_up, e_up = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )  # fmt: skip
        low = max(stiffness[i] - delta, 0.0)
        _set_joint(robot_k, i, low)
        down, t_down, e_down = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )  # fmt: skip
        if low != stiffness[i] - delta:  # clipped at zero: J's difference needs K - delta
            _set_joint(robot_k, i, stiffness[i] - delta)
            down = rollout_cost(
                k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
                uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
            )[0]  # fmt: skip
        _set_joint(robot_k, i, stiffness[i])
        step = stiffness[i] + delta - low
        g_track[i] = (t_up - t_down) / step
        g_effort[i] = (e_up - e_down) / step
        grad[i] = (up - down) / (2.0 * delta)
    return g_track, g_effort, grad


@njit(cache=True)
def _descend(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    cost: float,
    track: float,
    effort: float,
    grad: Vector,
    stiffness_max: float,
    active: NDArray[np.bool_],
    robot_k: NDArray[np.float64],
    damping: NDArray[np.float64],
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    uk: NDArray[np.float64],
    ub: NDArray[np.float64],
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    learning_rate: float,
    iterations: int,
    delta: float,
    effort_mode: int,
    tolerance_rad: float,
) -> tuple[float, float, float]:
    """The iterations of :func:`projected_gradient_descent` from ``stiffness`` (changed in
    place) with its cost terms and gradient; returns (J, tracking part, effort part).

    A trial is scored by its cost alone; its gradient is computed only once it is accepted
    (a refused trial needs none), which is what the descent did before, for fewer rollouts.
    """
    trial = np.empty(3)
    step = learning_rate
    for _ in range(iterations):
        accepted = False
        for _halving in range(9):
            for i in range(3):
                value = stiffness[i] - step * grad[i]
                trial[i] = min(max(value, 0.0), stiffness_max) if active[i] else 0.0
            for i in range(3):
                _set_joint(robot_k, i, trial[i])
            c, t, e = rollout_cost(
                k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
                uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
            )  # fmt: skip
            if c <= cost:
                moved = 0.0
                for i in range(3):
                    moved += abs(trial[i] - stiffness[i])
                stiffness[:] = trial
                cost, track, effort = c, t, e
                grad = _central_gradient(
                    k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b,
                    passive_rest, uk, ub, user_tau, alpha, beta, dt, substeps, delta,
                    effort_mode, tolerance_rad,
                )  # fmt: skip
                accepted = moved > 1e-9
                step *= 2.0
                break
            step *= 0.5
        if not accepted:
            break
    return cost, track, effort


@njit(cache=True)
def projected_gradient_descent(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness0: Vector,
    stiffness_max: float,
    active: NDArray[np.bool_],
    robot_b: Vector,
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    learning_rate: float,
    iterations: int,
    delta: float,
    effort_mode: int = EFFORT_TOTAL,
    tolerance_rad: float = 0.0,
    user_k: NDArray[np.float64] | None = None,
    user_b: NDArray[np.float64] | None = None,
) -> tuple[Vector, float, float, float]:
    """``K <- clip(K - eta grad J(K), 0, K_max)`` ``iterations`` times (seed 002 eq. 6.4).

    The step adapts: a step that would raise the cost is halved (at most 8 times) before it
    is taken, and after a successful step the next one is tried twice as long. A learning rate
    that does not suit the current weights therefore slows the descent for a few iterations
    instead of making it oscillate or stall. Returns (K, J, tracking part, effort part).
    """
    stiffness = stiffness0.copy()
    robot_k, damping, uk, ub = _impedance_arrays(
        q_ref.shape[0] - 1, stiffness, active, robot_b, user_k, user_b
    )
    cost, track, effort = rollout_cost(
        k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
    )  # fmt: skip
    grad = _central_gradient(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    cost, track, effort = _descend(
        k, x0, q_ref, stiffness, cost, track, effort, grad, stiffness_max, active, robot_k,
        damping, passive_k, passive_b, passive_rest, uk, ub, user_tau, alpha, beta, dt,
        substeps, learning_rate, iterations, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    return stiffness, cost, track, effort


@njit(cache=True)
def mpc_solve(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness0: Vector,
    stiffness_max: float,
    active: NDArray[np.bool_],
    robot_b: Vector,
    passive_k: Vector,
    passive_b: Vector,
    passive_rest: Vector,
    user_tau: Vector,
    alpha: Vector,
    beta: Vector,
    dt: float,
    substeps: int,
    learning_rate: float,
    iterations: int,
    delta: float,
    effort_mode: int,
    tolerance_rad: float,
    user_k: NDArray[np.float64],
    user_b: NDArray[np.float64],
    max_change: float,
    q_desired: Vector,
    out: NDArray[np.float64],
) -> tuple[float, float, float]:
    """The MPC's whole solve in one compiled call (one dispatch per tick instead of one per
    kernel, and the start's rollouts shared between the explanation and the descent).

    The cost-term gradients at ``stiffness0`` (:func:`cost_term_gradients`), the descent
    (:func:`projected_gradient_descent`), then the rate limit: the stiffness moves towards the
    optimum by at most ``max_change`` (N m/rad per tick) and is zero at joints not ``active``;
    the robot's torque at ``x0`` follows from the impedance law about ``q_desired``.

    ``out`` (6, 3) receives: the new stiffness, the robot torque, the change (new - old), the
    rate-limited joints (1.0 / 0.0), the tracking and the effort gradient. Returns (J,
    tracking part, effort part) at the optimum before the rate limit.
    """
    stiffness = stiffness0.copy()
    robot_k, damping, uk, ub = _impedance_arrays(
        q_ref.shape[0] - 1, stiffness, active, robot_b, user_k, user_b
    )
    cost, track, effort = rollout_cost(
        k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
    )  # fmt: skip
    g_track, g_effort, grad = _term_gradients(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    cost, track, effort = _descend(
        k, x0, q_ref, stiffness, cost, track, effort, grad, stiffness_max, active, robot_k,
        damping, passive_k, passive_b, passive_rest, uk, ub, user_tau, alpha, beta, dt,
        substeps, learning_rate, iterations, delta, effort_mode, tolerance_rad,
    )  # fmt: skip
    for i in range(3):
        wanted = stiffness[i] - stiffness0[i]
        change = min(max(wanted, -max_change), max_change)
        new = stiffness0[i] + change if active[i] else 0.0
        out[0, i] = new
        out[1, i] = new * (q_desired[i] - x0[i]) - robot_b[i] * x0[3 + i] if active[i] else 0.0
        out[2, i] = change
        out[3, i] = 1.0 if abs(wanted) > max_change and active[i] else 0.0
        out[4, i] = g_track[i] if active[i] else 0.0
        out[5, i] = g_effort[i] if active[i] else 0.0
    return cost, track, effort
