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

Every kernel takes one :class:`RolloutProblem`, built by :func:`rollout_problem`: the leg's
constants, the start state and the reference, and three packed arrays whose rows and entries
are named by the ``H_*``, ``J_*`` and ``S_*`` indices below (as :mod:`controller.system.kernels`
packs its parameters). The MPC builds its problem when its parameters change and writes each
tick's inputs into the arrays in place: the tick builds no array to call the solve, and one
compiled signature serves every tick.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from controller.model.dynamics import (
    forward_dynamics_terms,
    forward_dynamics_trig,
    rotate_trig,
    trig_of,
)
from controller.model.impedance import impedance_law

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

EFFORT_TOTAL = 0
EFFORT_ASSIST = 1
EFFORT_ASSIST_AND_DAMPER = 2

# Planes of ``RolloutProblem.horizon`` (N_HORIZON, N, 3): the impedances per tick of the horizon.
(
    H_ROBOT_K,  # robot stiffness in force during ticks 0..N-1 (zero at joints it lacks)
    H_ROBOT_B,  # robot damping per tick
    H_USER_K,  # the patient's stiffness about the reference per tick
    H_USER_B,  # the patient's damping per tick
) = range(4)
N_HORIZON = 4

# Rows of ``RolloutProblem.joint`` (N_JOINT, 3): one value per joint.
(
    J_ACTIVE,  # 1.0 at the joints the robot drives (the ones the MPC optimises), else 0.0
    J_DAMPING,  # the robot damping the MPC holds over the horizon
    J_STIFFNESS0,  # the stiffness in force before the tick: the MPC's warm start
    J_Q_DESIRED,  # the impedance law's target at ``x0`` (the MPC's torque)
    J_QD_DESIRED,  # the damper's target velocity at ``x0`` (zero under the seed's law)
    J_PASSIVE_K,  # springs and dampers of passive joints about their rest angles
    J_PASSIVE_B,
    J_PASSIVE_REST,
    J_USER_TAU,  # the patient torque held over the horizon (an estimate), added to the law
    J_ALPHA,  # weight of the squared error (1/rad^2)
    J_BETA,  # weight of the squared torque (1/(N m)^2)
) = range(11)
N_JOINT = 11

# Entries of ``RolloutProblem.scalar`` (N_SCALAR,).
(
    S_DT,  # tick, s
    S_SUBSTEPS,  # integration sub-steps per tick
    S_EFFORT_MODE,  # EFFORT_TOTAL, EFFORT_ASSIST or EFFORT_ASSIST_AND_DAMPER
    S_TOLERANCE_RAD,  # the error tolerance ``tol`` of the assist modes
    S_STIFFNESS_MAX,  # the descent's bound K_max, N m/rad
    S_LEARNING_RATE,  # the descent's first gradient step where the cost is not convex
    S_ITERATIONS,  # the descent's most steps
    S_DELTA,  # the finite-difference step of the gradient and curvature, N m/rad
    S_MAX_CHANGE,  # the rate limit: most change of the MPC's stiffness in one tick, N m/rad
) = range(9)
N_SCALAR = 9


class RolloutProblem(NamedTuple):
    """One prediction problem, as every kernel of this module takes it (a tuple of arrays
    numba passes by reference: a kernel that writes into one, the caller sees it)."""

    leg: Vector
    """Leg constants (:attr:`controller.model.dynamics.LegModel.constants`)."""
    x0: Vector
    """(6,) ``[q, q']`` at the start of the horizon."""
    q_ref: Matrix
    """(N + 1, 3) the reference at ticks 0..N (model angles, rad)."""
    qd_ref: Matrix
    """(N + 1, 3) the damper's target velocity at ticks 0..N (rad/s): the reference's under
    ``damping_on = "velocity_error"``, zero under the seed's law
    (:mod:`controller.model.impedance`)."""
    horizon: NDArray[np.float64]
    """(N_HORIZON, N, 3) the ``H_*`` planes; the MPC's kernels write the robot's two."""
    joint: Matrix
    """(N_JOINT, 3) the ``J_*`` rows."""
    scalar: Vector
    """(N_SCALAR,) the ``S_*`` entries."""


def rollout_problem(
    leg: ArrayLike,
    horizon: int,
    *,
    dt_s: float,
    substeps: int,
    effort_mode: int = EFFORT_TOTAL,
    tolerance_rad: float = 0.0,
    stiffness_max: float = math.inf,
    learning_rate: float = 1.0,
    iterations: int = 0,
    delta: float = 0.01,
    max_change: float = math.inf,
    alpha: ArrayLike,
    beta: ArrayLike,
    passive_k: ArrayLike,
    passive_b: ArrayLike,
    passive_rest: ArrayLike,
    active: ArrayLike = True,
    damping: ArrayLike = 0.0,
    stiffness0: ArrayLike = 0.0,
    q_desired: ArrayLike = 0.0,
    qd_desired: ArrayLike = 0.0,
    user_tau: ArrayLike = 0.0,
    robot_k: ArrayLike = 0.0,
    robot_b: ArrayLike = 0.0,
    user_k: ArrayLike = 0.0,
    user_b: ArrayLike = 0.0,
    x0: ArrayLike = 0.0,
    q_ref: ArrayLike = 0.0,
    qd_ref: ArrayLike = 0.0,
) -> RolloutProblem:
    """A :class:`RolloutProblem` of ``horizon`` ticks, each array C-contiguous and its own.

    The keywords are the ``S_*`` entries, the ``J_*`` rows ((3,) or one value for all joints)
    and the ``H_*`` planes ((N, 3) or broadcast to it), by their names in lower case; what is
    not given is zero (the descent's bounds unlimited). The descent's settings and ``active``,
    ``damping``, ``stiffness0``, ``q_desired`` are read by the MPC's kernels only, which
    write the robot's planes themselves; a caller that predicts with its own impedance per
    tick (the per-step optimum) gives ``robot_k`` and ``robot_b``. What changes every tick is
    written into the arrays afterwards.
    """
    problem = RolloutProblem(
        leg=np.array(leg, dtype=np.float64),
        x0=np.zeros(6),
        q_ref=np.zeros((horizon + 1, 3)),
        qd_ref=np.zeros((horizon + 1, 3)),
        horizon=np.zeros((N_HORIZON, horizon, 3)),
        joint=np.zeros((N_JOINT, 3)),
        scalar=np.zeros(N_SCALAR),
    )
    scalars = (
        (S_DT, dt_s), (S_SUBSTEPS, substeps), (S_EFFORT_MODE, effort_mode),
        (S_TOLERANCE_RAD, tolerance_rad), (S_STIFFNESS_MAX, stiffness_max),
        (S_LEARNING_RATE, learning_rate), (S_ITERATIONS, iterations), (S_DELTA, delta),
        (S_MAX_CHANGE, max_change),
    )  # fmt: skip
    for index, number in scalars:
        problem.scalar[index] = number
    rows = (
        (J_ACTIVE, np.asarray(active, dtype=bool)), (J_DAMPING, damping),
        (J_STIFFNESS0, stiffness0), (J_Q_DESIRED, q_desired), (J_QD_DESIRED, qd_desired),
        (J_PASSIVE_K, passive_k),
        (J_PASSIVE_B, passive_b), (J_PASSIVE_REST, passive_rest), (J_USER_TAU, user_tau),
        (J_ALPHA, alpha), (J_BETA, beta),
    )  # fmt: skip
    for row, values in rows:
        problem.joint[row] = values
    planes = ((H_ROBOT_K, robot_k), (H_ROBOT_B, robot_b), (H_USER_K, user_k), (H_USER_B, user_b))
    for plane, values in planes:
        problem.horizon[plane] = values
    problem.x0[:] = x0
    problem.q_ref[:] = q_ref
    problem.qd_ref[:] = qd_ref
    return problem


@njit(cache=True)
def rollout_cost(problem: RolloutProblem, carry_trig: bool = False) -> tuple[float, float, float]:
    """Predict the problem's N ticks from ``x0``; returns (J, sum of alpha terms, sum of beta
    terms).

    The robot acts with the ``H_ROBOT_*`` impedance about the reference, the patient with
    ``H_USER_*`` about it plus the held ``J_USER_TAU``, passive joints with their springs.

    ``carry_trig``: carry the sines and cosines of the angles along the rollout by the
    addition theorems (:func:`~controller.model.dynamics.rotate_trig`) instead of calling libm
    at every sub-step: the same prediction to about 1e-13, in half the time. The MPC's kernels
    carry them; the default keeps the libm form bit for bit (the per-step optimum's SLSQP
    over a whole swing is sensitive to the last bits).

    The cost sums ticks 1..N: the error the chosen stiffness leads to and the torque the
    robot would apply there, as in eq. 6.3.
    """
    k, x0, q_ref, qd_ref = problem.leg, problem.x0, problem.q_ref, problem.qd_ref
    robot_k = problem.horizon[H_ROBOT_K]
    robot_b = problem.horizon[H_ROBOT_B]
    user_k = problem.horizon[H_USER_K]
    user_b = problem.horizon[H_USER_B]
    joint = problem.joint
    passive_k, passive_b, passive_rest = (
        joint[J_PASSIVE_K],
        joint[J_PASSIVE_B],
        joint[J_PASSIVE_REST],
    )
    user_tau, alpha, beta = joint[J_USER_TAU], joint[J_ALPHA], joint[J_BETA]
    dt = problem.scalar[S_DT]
    substeps = int(problem.scalar[S_SUBSTEPS])
    effort_mode = int(problem.scalar[S_EFFORT_MODE])
    tolerance_rad = problem.scalar[S_TOLERANCE_RAD]
    n = robot_k.shape[0]
    h = dt / substeps
    q0, q1, q2 = x0[0], x0[1], x0[2]
    w0, w1, w2 = x0[3], x0[4], x0[5]
    sc = trig_of(q0, q1, q2) if carry_trig else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    track = 0.0
    effort = 0.0
    for j in range(n):
        # Robot torque for this tick, from the state at its start (zero-order hold).
        ta0 = impedance_law(robot_k[j, 0], robot_b[j, 0], q_ref[j, 0], q0, qd_ref[j, 0], w0)
        ta1 = impedance_law(robot_k[j, 1], robot_b[j, 1], q_ref[j, 1], q1, qd_ref[j, 1], w1)
        ta2 = impedance_law(robot_k[j, 2], robot_b[j, 2], q_ref[j, 2], q2, qd_ref[j, 2], w2)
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
        d0 = robot_b[jn, 0] * (w0 - qd_ref[j + 1, 0])  # the damper part
        d1 = robot_b[jn, 1] * (w1 - qd_ref[j + 1, 1])
        d2 = robot_b[jn, 2] * (w2 - qd_ref[j + 1, 2])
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
def _active(problem: RolloutProblem, i: int) -> bool:
    """Whether the robot drives joint ``i``."""
    return problem.joint[J_ACTIVE, i] != 0.0


@njit(cache=True)
def _hold(problem: RolloutProblem, stiffness: Vector) -> None:
    """The robot's planes for ``stiffness`` (zero at joints not driven) and the ``J_DAMPING``
    held over the whole horizon."""
    robot_k = problem.horizon[H_ROBOT_K]
    robot_b = problem.horizon[H_ROBOT_B]
    for j in range(robot_k.shape[0]):
        for i in range(3):
            robot_k[j, i] = stiffness[i] if _active(problem, i) else 0.0
            robot_b[j, i] = problem.joint[J_DAMPING, i]


@njit(cache=True)
def _set_joint(problem: RolloutProblem, i: int, value: float) -> None:
    """Hold joint ``i``'s robot stiffness at ``value`` over the whole horizon."""
    robot_k = problem.horizon[H_ROBOT_K]
    for j in range(robot_k.shape[0]):
        robot_k[j, i] = value


@njit(cache=True)
def _central_differences(
    problem: RolloutProblem, stiffness: Vector, grad: Vector, up: Vector, down: Vector
) -> None:
    """dJ/dK into ``grad`` (3,) by central differences of ``S_DELTA`` about ``stiffness``
    (the robot's stiffness plane holds it on entry and on return), and ``J(K +- delta e_i)``
    into ``up`` and ``down``, from which the descent reads the curvature; zero at joints not
    driven."""
    delta = problem.scalar[S_DELTA]
    for i in range(3):
        grad[i] = 0.0
        up[i] = 0.0
        down[i] = 0.0
        if not _active(problem, i):
            continue
        _set_joint(problem, i, stiffness[i] + delta)
        up[i] = rollout_cost(problem, True)[0]
        _set_joint(problem, i, stiffness[i] - delta)
        down[i] = rollout_cost(problem, True)[0]
        _set_joint(problem, i, stiffness[i])
        grad[i] = (up[i] - down[i]) / (2.0 * delta)


@njit(cache=True)
def constant_stiffness_cost_and_gradient(
    problem: RolloutProblem, stiffness: Vector
) -> tuple[float, float, float, Vector]:
    """J and dJ/dK for ``stiffness`` (3,) held over the horizon with ``J_DAMPING`` (the
    MPC's prediction; the cost and gradient SciPy's baseline is given). Writes the robot's
    planes.

    Returns (J, tracking part, effort part, gradient (3,) — zero at joints not driven).
    """
    _hold(problem, stiffness)
    cost, track, effort = rollout_cost(problem, True)
    grad = np.zeros(3)
    _central_differences(problem, stiffness, grad, np.empty(3), np.empty(3))
    return cost, track, effort, grad


@njit(cache=True)
def _term_gradients(
    problem: RolloutProblem, stiffness: Vector, up_costs: Vector, down_costs: Vector
) -> tuple[Vector, Vector, Vector]:
    """(d tracking/dK, d effort/dK, dJ/dK) at ``stiffness`` (held in the robot's plane).

    What the MPC's explanation reads: a negative tracking gradient pushes the stiffness up (a
    stiffer robot would cut the predicted error), a positive effort gradient pushes it down.
    The term gradients step down to ``max(K - delta, 0)`` (a stiffness the robot can have);
    dJ/dK is :func:`_central_differences`', whose rollouts are the same ones where
    ``K >= delta``, so they are shared (the MPC's tick needs both), and so are
    ``J(K +- delta e_i)`` (into ``up_costs``, ``down_costs``: the descent's curvature).
    """
    delta = problem.scalar[S_DELTA]
    g_track = np.zeros(3)
    g_effort = np.zeros(3)
    grad = np.zeros(3)
    for i in range(3):
        up_costs[i] = 0.0
        down_costs[i] = 0.0
        if not _active(problem, i):
            continue
        _set_joint(problem, i, stiffness[i] + delta)
        up, t_up, e_up = rollout_cost(problem, True)
        low = max(stiffness[i] - delta, 0.0)
        _set_joint(problem, i, low)
        down, t_down, e_down = rollout_cost(problem, True)
        if low != stiffness[i] - delta:  # clipped at zero: J's difference needs K - delta
            _set_joint(problem, i, stiffness[i] - delta)
            down = rollout_cost(problem, True)[0]
        _set_joint(problem, i, stiffness[i])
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
    problem: RolloutProblem,
    stiffness: Vector,
    cost: float,
    free: NDArray[np.bool_],
    up: Vector,
    down: Vector,
    hess: NDArray[np.float64],
) -> None:
    """d2J/dK2 (3, 3) at ``stiffness`` into ``hess``, over the ``free`` joints (zero elsewhere).

    The diagonal comes free with the central gradient's rollouts (``up``, ``down``: ``J`` at
    ``K +- delta e_i``, ``cost`` at ``K``); each pair of free joints costs one more rollout,
    ``J(K + delta e_i + delta e_j)``, for the forward difference of the cross term. The robot's
    stiffness plane holds ``stiffness`` on entry and on return.
    """
    delta = problem.scalar[S_DELTA]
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
            _set_joint(problem, i, stiffness[i] + delta)
            _set_joint(problem, j, stiffness[j] + delta)
            both = rollout_cost(problem, True)[0]
            _set_joint(problem, i, stiffness[i])
            _set_joint(problem, j, stiffness[j])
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
    problem: RolloutProblem, stiffness: Vector, step: float, direction: Vector, out: Vector
) -> bool:
    """``out = clip(K + step d, 0, K_max)`` (zero at joints not driven), held in the robot's
    stiffness plane; whether it differs from ``out`` as it was (a longer step that the bounds
    stop moves nothing)."""
    stiffness_max = problem.scalar[S_STIFFNESS_MAX]
    changed = False
    for i in range(3):
        value = min(max(stiffness[i] + step * direction[i], 0.0), stiffness_max)
        value = value if _active(problem, i) else 0.0
        changed = changed or value != out[i]
        out[i] = value
        _set_joint(problem, i, value)
    return changed


@njit(cache=True)
def _descend(
    problem: RolloutProblem,
    stiffness: Vector,
    cost: float,
    track: float,
    effort: float,
    grad: Vector,
    up: Vector,
    down: Vector,
) -> tuple[float, float, float]:
    """The stiffness in ``[0, K_max]`` that minimises J, from ``stiffness`` (changed in place),
    its cost terms and its central differences (``grad``, ``up``, ``down``); returns (J,
    tracking part, effort part). The robot's stiffness plane holds the stiffness on entry and
    on return.

    Seed 002 eq. 6.4, ``K <- clip(K - eta grad J(K), 0, K_max)``, with the step ``eta`` scaled
    by the inverse curvature: each of at most ``S_ITERATIONS`` iterations is a projected
    Newton step (Bertsekas): a joint at a bound that the gradient pushes out of it is held
    there, the others take ``-H^-1 g`` on the curvature of the same central differences,
    halved (at most 8 times) until the cost does not rise. Where the cost is not convex there,
    the step is the gradient's, ``S_LEARNING_RATE`` long at first, doubled while the cost
    keeps falling and remembered, as eq. 6.4 with the step adapted. A trial is scored by its
    cost alone; its derivatives are computed once it is accepted.

    The cost is smooth and close to quadratic in the stiffness, so Newton's step lands within
    about 1e-5 N m/rad of the optimum in two or three steps where ten gradient steps (the
    seed's rule, the step doubled or halved as it went) stopped up to 0.5 % above its cost.
    Each step needs only the central differences the gradient needs anyway (its curvature is
    the same three rollouts), plus one rollout per pair of actuated joints.
    """
    stiffness_max = problem.scalar[S_STIFFNESS_MAX]
    iterations = int(problem.scalar[S_ITERATIONS])
    trial = stiffness.copy()
    direction = np.zeros(3)
    free = np.zeros(3, dtype=np.bool_)
    hess = np.zeros((3, 3))
    gradient_step = problem.scalar[S_LEARNING_RATE]
    for iteration in range(iterations):
        if iteration > 0:
            _central_differences(problem, stiffness, grad, up, down)
        n_free = 0
        for i in range(3):
            held_low = stiffness[i] <= 0.0 and grad[i] > 0.0
            held_high = stiffness[i] >= stiffness_max and grad[i] < 0.0
            free[i] = _active(problem, i) and not (held_low or held_high)
            n_free += 1 if free[i] else 0
        if n_free == 0:
            break
        _hessian(problem, stiffness, cost, free, up, down, hess)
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
            _project(problem, stiffness, step, direction, trial)
            c, t, e = rollout_cost(problem, True)
            if c <= cost:
                accepted = True
                break
            step *= 0.5
            first_try = False
        if accepted and not newton and first_try:
            # not convex here: the minimum along the gradient may lie much further on
            longer = trial.copy()
            for _doubling in range(8):
                if not _project(problem, stiffness, 2.0 * step, direction, longer):
                    break
                c2, t2, e2 = rollout_cost(problem, True)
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
            _set_joint(problem, i, stiffness[i])
        if not accepted or moved <= 1e-9:
            break
        cost, track, effort = c, t, e
        if newton and step == 1.0 and longest < NEWTON_STEP_TOL:
            break
    return cost, track, effort


# Rows of :func:`mpc_solve`'s output (6, 3).
(
    OUT_STIFFNESS,  # the new stiffness, after the rate limit
    OUT_TORQUE,  # the robot torque at x0 by the impedance law
    OUT_CHANGE,  # new - old stiffness
    OUT_RATE_LIMITED,  # 1.0 where the optimum moved faster than S_MAX_CHANGE, else 0.0
    OUT_TRACKING_GRADIENT,  # d(tracking part)/dK at the warm start
    OUT_EFFORT_GRADIENT,  # d(effort part)/dK there
) = range(6)
N_OUT = 6


@njit(cache=True)
def mpc_solve(problem: RolloutProblem, out: NDArray[np.float64]) -> tuple[float, float, float]:
    """The MPC's whole solve in one compiled call (one dispatch per tick instead of one per
    kernel, and the start's rollouts shared between the explanation and the descent).

    The cost-term gradients at ``J_STIFFNESS0`` (:func:`_term_gradients`), the descent
    (:func:`_descend`), then the rate limit: the stiffness moves towards the optimum by at
    most ``S_MAX_CHANGE`` and is zero at joints not driven; the robot's torque at ``x0``
    follows from the impedance law about ``J_Q_DESIRED``. Writes the robot's planes.

    ``out`` (N_OUT, 3) receives the ``OUT_*`` rows. Returns (J, tracking part, effort part) at
    the optimum before the rate limit.
    """
    joint, x0 = problem.joint, problem.x0
    stiffness0 = joint[J_STIFFNESS0]
    max_change = problem.scalar[S_MAX_CHANGE]
    stiffness = stiffness0.copy()
    _hold(problem, stiffness)
    cost, track, effort = rollout_cost(problem, True)
    up, down = np.zeros(3), np.zeros(3)
    g_track, g_effort, grad = _term_gradients(problem, stiffness, up, down)
    cost, track, effort = _descend(problem, stiffness, cost, track, effort, grad, up, down)
    for i in range(3):
        active = _active(problem, i)
        wanted = stiffness[i] - stiffness0[i]
        change = min(max(wanted, -max_change), max_change)
        new = stiffness0[i] + change if active else 0.0
        torque = impedance_law(
            new, joint[J_DAMPING, i], joint[J_Q_DESIRED, i], x0[i], joint[J_QD_DESIRED, i],
            x0[3 + i],
        )  # fmt: skip
        out[OUT_STIFFNESS, i] = new
        out[OUT_TORQUE, i] = torque if active else 0.0
        out[OUT_CHANGE, i] = change
        out[OUT_RATE_LIMITED, i] = 1.0 if abs(wanted) > max_change and active else 0.0
        out[OUT_TRACKING_GRADIENT, i] = g_track[i] if active else 0.0
        out[OUT_EFFORT_GRADIENT, i] = g_effort[i] if active else 0.0
    return cost, track, effort
