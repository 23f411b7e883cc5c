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
def _central_differences(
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
    grad: Vector,
    up: Vector,
    down: Vector,
) -> None:
    """dJ/dK into ``grad`` (3,) by central differences of ``delta`` about ``stiffness``
    (``robot_k`` holds it on entry and on return), and ``J(K +- delta e_i)`` into ``up`` and
    ``down``, from which the descent reads the curvature; zero at joints not ``active``."""
    for i in range(3):
        grad[i] = 0.0
        up[i] = 0.0
        down[i] = 0.0
        if not active[i]:
            continue
        _set_joint(robot_k, i, stiffness[i] + delta)
        up[i] = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )[0]  # fmt: skip
        _set_joint(robot_k, i, stiffness[i] - delta)
        down[i] = rollout_cost(
            k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
            uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
        )[0]  # fmt: skip
        _set_joint(robot_k, i, stiffness[i])
        grad[i] = (up[i] - down[i]) / (2.0 * delta)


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
    """dJ/dK (3,) of :func:`_central_differences` (the gradient SciPy's baseline is given)."""
    grad = np.zeros(3)
    _central_differences(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
        grad, np.empty(3), np.empty(3),
    )  # fmt: skip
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
        np.empty(3), np.empty(3),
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
    up_costs: Vector,
    down_costs: Vector,
) -> tuple[Vector, Vector, Vector]:
    """(d tracking/dK, d effort/dK, dJ/dK) at ``stiffness`` (held in ``robot_k``).

    The term gradients step down to ``max(K - delta, 0)`` (a stiffness the robot can have);
    dJ/dK is :func:`_central_differences`', whose rollouts are the same ones where
    ``K >= delta``, so they are shared (the MPC's tick needs both), and so are
    ``J(K +- delta e_i)`` (into ``up_costs``, ``down_costs``: the descent's curvature).
    """
    g_track = np.zeros(3)
    g_effort = np.zeros(3)
    grad = np.zeros(3)
    for i in range(3):
        up_costs[i] = 0.0
        down_costs[i] = 0.0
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
        up_costs[i] = up
        down_costs[i] = down
    return g_track, g_effort, grad


NEWTON_STEP_TOL = 0.05
"""N m/rad: a full Newton step shorter than this ends the descent. The cost is close to
quadratic in the stiffness (Newton converges quadratically: on recorded ticks a 0.05 step
was followed by one of about 1e-5), so the stiffness is then at the optimum to far below
what the rate limit lets a tick change, and the cost to about 1e-12."""
ROUNDING_DECREASE = 1e-14
"""Relative: a Newton step predicted to lower J by less than this is rounding; none is taken."""


@njit(cache=True)
def _hessian(
    k: Vector,
    x0: Vector,
    q_ref: NDArray[np.float64],
    stiffness: Vector,
    cost: float,
    free: NDArray[np.bool_],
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
    up: Vector,
    down: Vector,
    hess: NDArray[np.float64],
) -> None:
    """d2J/dK2 (3, 3) at ``stiffness`` into ``hess``, over the ``free`` joints (zero elsewhere).

    The diagonal comes free with the central gradient's rollouts (``up``, ``down``: ``J`` at
    ``K +- delta e_i``, ``cost`` at ``K``); each pair of free joints costs one more rollout,
    ``J(K + delta e_i + delta e_j)``, for the forward difference of the cross term. ``robot_k``
    holds ``stiffness`` on entry and on return.
    """
    d2 = delta * delta
    for i in range(3):
        for j in range(3):
            hess[i, j] = 0.0
        if free[i]:
            hess[i, i] = (up[i] - 2.0 * cost + down[i]) / d2
    for i in range(3):
        for j in range(i + 1, 3):
            if not (free[i] and free[j]):
                continue
            _set_joint(robot_k, i, stiffness[i] + delta)
            _set_joint(robot_k, j, stiffness[j] + delta)
            both = rollout_cost(
                k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
                uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
            )[0]  # fmt: skip
            _set_joint(robot_k, i, stiffness[i])
            _set_joint(robot_k, j, stiffness[j])
            hess[i, j] = hess[j, i] = (both - up[i] - up[j] + cost) / d2


@njit(cache=True)
def _newton_direction(
    grad: Vector, hess: NDArray[np.float64], free: NDArray[np.bool_], direction: Vector
) -> bool:
    """``direction = -H^-1 g`` over the ``free`` joints (zero elsewhere), by Cholesky; False
    where ``H`` is not positive definite there (the cost is not convex: no Newton step)."""
    chol = np.zeros((3, 3))
    for i in range(3):
        if not free[i]:
            continue
        for j in range(i + 1):
            if not free[j]:
                continue
            acc = hess[i, j]
            for m in range(j):
                acc -= chol[i, m] * chol[j, m]
            if i == j:
                if not acc > 0.0:
                    return False
                chol[i, i] = np.sqrt(acc)
            else:
                chol[i, j] = acc / chol[j, j]
    y = np.zeros(3)
    for i in range(3):
        if free[i]:
            acc = -grad[i]
            for m in range(i):
                acc -= chol[i, m] * y[m]
            y[i] = acc / chol[i, i]
    for i in range(2, -1, -1):
        direction[i] = 0.0
        if free[i]:
            acc = y[i]
            for m in range(i + 1, 3):
                acc -= chol[m, i] * direction[m]
            direction[i] = acc / chol[i, i]
    return True


@njit(cache=True)
def _project(
    stiffness: Vector,
    step: float,
    direction: Vector,
    active: NDArray[np.bool_],
    stiffness_max: float,
    robot_k: NDArray[np.float64],
    out: Vector,
) -> bool:
    """``out = clip(K + step d, 0, K_max)`` (zero at joints not ``active``), held in
    ``robot_k``; whether it differs from ``out`` as it was (a longer step that the bounds
    stop moves nothing)."""
    changed = False
    for i in range(3):
        value = min(max(stiffness[i] + step * direction[i], 0.0), stiffness_max)
        value = value if active[i] else 0.0
        changed = changed or value != out[i]
        out[i] = value
        _set_joint(robot_k, i, value)
    return changed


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
    up: Vector,
    down: Vector,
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
    place), its cost terms and its central differences (``grad``, ``up``, ``down``); returns
    (J, tracking part, effort part). ``robot_k`` holds the stiffness on entry and on return.

    Each iteration is a projected Newton step (Bertsekas): a joint at a bound that the
    gradient pushes out of it is held there, the others take ``-H^-1 g`` on the curvature of
    the same central differences, halved (at most 8 times) until the cost does not rise. Where
    the cost is not convex there, the step is the gradient's, ``learning_rate`` long at first,
    doubled while the cost keeps falling and remembered, as eq. 6.4 with the step adapted. A
    trial is scored by its cost alone; its derivatives are computed once it is accepted.
    """
    trial = stiffness.copy()
    direction = np.zeros(3)
    free = np.zeros(3, dtype=np.bool_)
    hess = np.zeros((3, 3))
    gradient_step = learning_rate
    for iteration in range(iterations):
        if iteration > 0:
            _central_differences(
                k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b,
                passive_rest, uk, ub, user_tau, alpha, beta, dt, substeps, delta,
                effort_mode, tolerance_rad, grad, up, down,
            )  # fmt: skip
        n_free = 0
        for i in range(3):
            held_low = stiffness[i] <= 0.0 and grad[i] > 0.0
            held_high = stiffness[i] >= stiffness_max and grad[i] < 0.0
            free[i] = active[i] and not (held_low or held_high)
            n_free += 1 if free[i] else 0
        if n_free == 0:
            break
        _hessian(
            k, x0, q_ref, stiffness, cost, free, robot_k, damping, passive_k, passive_b,
            passive_rest, uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode,
            tolerance_rad, up, down, hess,
        )  # fmt: skip
        newton = _newton_direction(grad, hess, free, direction)
        if newton:
            decrease = 0.0
            for i in range(3):
                decrease -= grad[i] * direction[i]
            if 0.5 * decrease <= ROUNDING_DECREASE * abs(cost):
                break
            step = 1.0
        else:
            for i in range(3):
                direction[i] = -grad[i] if free[i] else 0.0
            step = gradient_step
        accepted = False
        first_try = True
        for _halving in range(9):
            _project(stiffness, step, direction, active, stiffness_max, robot_k, trial)
            c, t, e = rollout_cost(
                k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
                uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
            )  # fmt: skip
            if c <= cost:
                accepted = True
                break
            step *= 0.5
            first_try = False
        if accepted and not newton and first_try:
            # not convex here: the minimum along the gradient may lie much further on
            longer = trial.copy()
            for _doubling in range(8):
                if not _project(stiffness, 2.0 * step, direction, active, stiffness_max,
                                robot_k, longer):  # fmt: skip
                    break
                c2, t2, e2 = rollout_cost(
                    k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
                    uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad,
                    True,
                )  # fmt: skip
                if not c2 < c:
                    break
                step *= 2.0
                trial[:] = longer
                c, t, e = c2, t2, e2
        if not newton:
            gradient_step = 2.0 * step if accepted else step
        if not accepted:
            trial[:] = stiffness
        moved = 0.0
        longest = 0.0
        for i in range(3):
            moved = max(moved, abs(trial[i] - stiffness[i]))
            longest = max(longest, abs(direction[i]))
            stiffness[i] = trial[i]
            _set_joint(robot_k, i, stiffness[i])
        if not accepted or moved <= 1e-9:
            break
        cost, track, effort = c, t, e
        if newton and step == 1.0 and longest < NEWTON_STEP_TOL:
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
    """The stiffness in ``[0, K_max]`` that minimises J, from ``stiffness0`` (seed 002 eq. 6.4,
    ``K <- clip(K - eta grad J(K), 0, K_max)``, with the step ``eta`` scaled by the inverse
    curvature: a projected Newton descent, at most ``iterations`` steps; see
    :func:`_descend`). Returns (K, J, tracking part, effort part).

    The cost is smooth and close to quadratic in the stiffness, so Newton's step lands within
    about 1e-5 N m/rad of the optimum in two or three steps where ten gradient steps (the
    seed's rule, the step doubled or halved as it went) stopped up to 0.5 % above its cost.
    Each step needs only the central differences the gradient needs anyway (its curvature is
    the same three rollouts), plus one rollout per pair of actuated joints.
    """
    stiffness = stiffness0.copy()
    robot_k, damping, uk, ub = _impedance_arrays(
        q_ref.shape[0] - 1, stiffness, active, robot_b, user_k, user_b
    )
    cost, track, effort = rollout_cost(
        k, x0, q_ref, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, effort_mode, tolerance_rad, True,
    )  # fmt: skip
    grad, up, down = np.zeros(3), np.zeros(3), np.zeros(3)
    _central_differences(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
        grad, up, down,
    )  # fmt: skip
    cost, track, effort = _descend(
        k, x0, q_ref, stiffness, cost, track, effort, grad, up, down, stiffness_max, active,
        robot_k, damping, passive_k, passive_b, passive_rest, uk, ub, user_tau, alpha, beta,
        dt, substeps, learning_rate, iterations, delta, effort_mode, tolerance_rad,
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
    up, down = np.zeros(3), np.zeros(3)
    g_track, g_effort, grad = _term_gradients(
        k, x0, q_ref, stiffness, active, robot_k, damping, passive_k, passive_b, passive_rest,
        uk, ub, user_tau, alpha, beta, dt, substeps, delta, effort_mode, tolerance_rad,
        up, down,
    )  # fmt: skip
    cost, track, effort = _descend(
        k, x0, q_ref, stiffness, cost, track, effort, grad, up, down, stiffness_max, active,
        robot_k, damping, passive_k, passive_b, passive_rest, uk, ub, user_tau, alpha, beta,
        dt, substeps, learning_rate, iterations, delta, effort_mode, tolerance_rad,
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
