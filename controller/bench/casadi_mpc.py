"""The MPC's stiffness problem written for CasADi: the second baseline of ``bench tick``.

The same problem as :func:`controller.control.rollout.mpc_solve` solves (horizon, sub-steps,
leg model, impedance law, patient model, cost incl. the ``assist`` effort and its tolerance,
bounds ``0 <= K <= K_max`` on the actuated joints), as a symbolic expression graph: the leg's
closed form (:mod:`controller.model.dynamics`, Appendix A of seed 002) with CasADi's own sine
and cosine, the same semi-implicit Euler sub-steps, and the stiffness as the decision
variable. One ``nlpsol`` is built per configuration; each tick is one call with the tick's
data as parameters. The solver is CasADi's SQP method with qpOASES and the exact Hessian by
algorithmic differentiation, its fastest configuration for this problem (IPOPT took about
ten times longer in the field notes).

CasADi is the optional ``bench`` extra: ``pip install exotutor[bench]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.control.rollout import (
    EFFORT_TOTAL,
    H_USER_B,
    H_USER_K,
    J_ACTIVE,
    J_ALPHA,
    J_BETA,
    J_DAMPING,
    J_PASSIVE_B,
    J_PASSIVE_K,
    J_PASSIVE_REST,
    J_STIFFNESS0,
    J_USER_TAU,
    S_DT,
    S_EFFORT_MODE,
    S_STIFFNESS_MAX,
    S_SUBSTEPS,
    S_TOLERANCE_RAD,
    RolloutProblem,
)
from controller.model import dynamics as dyn

Vector = NDArray[np.float64]


def available() -> bool:
    """Whether CasADi is installed (the ``bench`` extra)."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def _forward_dynamics(ca: Any, k: Vector, q: list[Any], w: list[Any], t: list[Any]) -> list[Any]:
    """q'' of :func:`controller.model.dynamics.forward_dynamics_terms`, symbolically."""
    qh, qk, qa = q
    a2 = k[dyn._A2] * ca.cos(qk)
    a3 = k[dyn._A3] * ca.cos(qk + qa)
    a4 = k[dyn._A4] * ca.cos(qa)
    h33 = k[dyn._I3]
    h23 = h33 + a4
    h22 = k[dyn._I2] + 2.0 * a4
    h13 = h23 + a3
    h12 = h22 + a2 + a3
    h11 = k[dyn._A1] + 2.0 * (a2 + a3 + a4)
    c = k[dyn._A4] * ca.sin(qa)
    b = k[dyn._A3] * ca.sin(qk + qa) + c
    a = k[dyn._A2] * ca.sin(qk) + k[dyn._A3] * ca.sin(qk + qa)
    g3 = k[dyn._G3] * ca.cos(qh + qk + qa)
    g2 = k[dyn._G2] * ca.cos(qh + qk) + g3
    g1 = k[dyn._G1] * ca.cos(qh) + g2
    w1, w2, w3 = w
    w12 = w1 + w2
    w123 = w12 + w3
    r1 = (-a * w2 - b * w3) * w1 + (-a * w12 - b * w3) * w2 - b * w123 * w3 + g1
    r2 = (a * w1 - c * w3) * w1 - c * w3 * w2 - c * w123 * w3 + g2
    r3 = (b * w1 + c * w2) * w1 + c * w12 * w2 + g3
    b1, b2, b3 = t[0] - r1, t[1] - r2, t[2] - r3
    k11 = h22 * h33 - h23 * h23  # the cofactor solve, as the compiled kernel
    k12 = h13 * h23 - h12 * h33
    k13 = h12 * h23 - h13 * h22
    k22 = h11 * h33 - h13 * h13
    k23 = h12 * h13 - h11 * h23
    k33 = h11 * h22 - h12 * h12
    det = h11 * k11 + h12 * k12 + h13 * k13
    return [
        (k11 * b1 + k12 * b2 + k13 * b3) / det,
        (k12 * b1 + k22 * b2 + k23 * b3) / det,
        (k13 * b1 + k23 * b2 + k33 * b3) / det,
    ]


@dataclass
class CasadiStiffnessProblem:
    """One CasADi solver for a fixed configuration; :meth:`solve` takes a tick's data.

    ``template``: a problem of :func:`~controller.control.rollout.mpc_solve`'s, whose constant
    part the solver is built for: leg constants, horizon, tick and sub-steps, actuated joints,
    robot damping, passive springs, weights, effort mode and tolerance, the stiffness bound.
    """

    template: RolloutProblem
    solver: str = "sqp"
    """``sqp`` (SQP, CasADi's own QP solver qrqp), ``sqp-qpoases`` or ``ipopt``."""
    hessian: str = "limited-memory"
    """``limited-memory`` (BFGS from gradients) or ``exact`` (second-order AD)."""

    def __post_init__(self) -> None:
        import casadi as ca

        joint, scalar = self.template.joint, self.template.scalar
        self.k = self.template.leg.copy()
        self.horizon = self.template.horizon.shape[1]
        self.dt = float(scalar[S_DT])
        self.substeps = int(scalar[S_SUBSTEPS])
        self.robot_b = joint[J_DAMPING].copy()
        self.passive_k = joint[J_PASSIVE_K].copy()
        self.passive_b = joint[J_PASSIVE_B].copy()
        self.passive_rest = joint[J_PASSIVE_REST].copy()
        self.alpha = joint[J_ALPHA].copy()
        self.beta = joint[J_BETA].copy()
        self.effort_mode = int(scalar[S_EFFORT_MODE])
        self.tolerance_rad = float(scalar[S_TOLERANCE_RAD])
        self.stiffness_max = float(scalar[S_STIFFNESS_MAX])
        n, idx = self.horizon, np.flatnonzero(joint[J_ACTIVE])
        self._idx = idx
        x = ca.SX.sym("K", len(idx))
        x0 = ca.SX.sym("x0", 6)
        q_ref = ca.SX.sym("q_ref", n + 1, 3)
        qd_ref = ca.SX.sym("qd_ref", n + 1, 3)
        user_tau = ca.SX.sym("user_tau", 3)
        user_k = ca.SX.sym("user_k", n, 3)
        user_b = ca.SX.sym("user_b", n, 3)
        gains: list[Any] = [0.0, 0.0, 0.0]
        for m, i in enumerate(idx):
            gains[i] = x[m]
        cost = self._rollout(ca, gains, x0, q_ref, qd_ref, user_tau, user_k, user_b)
        params = ca.vertcat(
            x0, ca.vec(q_ref), ca.vec(qd_ref), user_tau, ca.vec(user_k), ca.vec(user_b)
        )
        self._cost = ca.Function("J", [x, params], [cost])
        nlp = {"x": x, "p": params, "f": cost}
        quiet: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if self.solver == "ipopt":
            options: dict[str, Any] = quiet | {"ipopt.print_level": 0, "ipopt.sb": "yes"}
            options["ipopt.hessian_approximation"] = self.hessian
            self._solver = ca.nlpsol("stiffness", "ipopt", nlp, options)
        else:
            qp: dict[str, Any] = {
                "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False},
            }  # fmt: skip
            if self.solver == "sqp-qpoases":
                qp = {"qpsol": "qpoases", "qpsol_options": {"printLevel": "none"}}
            options = quiet | qp | {
                "print_header": False, "print_iteration": False, "print_status": False,
                "hessian_approximation": self.hessian,
            }  # fmt: skip
            self._solver = ca.nlpsol("stiffness", "sqpmethod", nlp, options)

    def _rollout(
        self,
        ca: Any,
        gains: list[Any],
        x0: Any,
        q_ref: Any,
        qd_ref: Any,
        user_tau: Any,
        user_k: Any,
        user_b: Any,
    ) -> Any:
        """J of :func:`~controller.control.rollout.rollout_cost` for a held stiffness."""
        h = self.dt / self.substeps
        q = [x0[0], x0[1], x0[2]]
        w = [x0[3], x0[4], x0[5]]
        pk, pb, pr, rb = self.passive_k, self.passive_b, self.passive_rest, self.robot_b
        tol2 = self.tolerance_rad**2
        cost = 0
        for j in range(self.horizon):
            ta = [gains[i] * (q_ref[j, i] - q[i]) + rb[i] * (qd_ref[j, i] - w[i]) for i in range(3)]
            for _ in range(self.substeps):
                t = [
                    ta[i]
                    + user_tau[i]
                    - pk[i] * (q[i] - pr[i])
                    - pb[i] * w[i]
                    + user_k[j, i] * (q_ref[j, i] - q[i])
                    - user_b[j, i] * w[i]
                    for i in range(3)
                ]
                acc = _forward_dynamics(ca, self.k, q, w, t)
                w = [w[i] + h * acc[i] for i in range(3)]
                q = [q[i] + h * w[i] for i in range(3)]
            for i in range(3):
                e = q_ref[j + 1, i] - q[i]
                spring = gains[i] * e
                cost += self.alpha[i] * e * e
                if self.effort_mode == EFFORT_TOTAL:
                    cost += self.beta[i] * (spring - rb[i] * (w[i] - qd_ref[j + 1, i])) ** 2
                else:
                    cost += self.beta[i] * (spring * spring + tol2 * gains[i] ** 2)
        return cost

    def _params(self, problem: RolloutProblem) -> Vector:
        """A tick's data (start, reference, held torque, patient impedance) as the solver's
        parameter vector."""
        return np.concatenate(
            [
                problem.x0,
                problem.q_ref.ravel(order="F"),
                problem.qd_ref.ravel(order="F"),
                problem.joint[J_USER_TAU],
                problem.horizon[H_USER_K].ravel(order="F"),
                problem.horizon[H_USER_B].ravel(order="F"),
            ]
        )

    def cost(self, stiffness: Vector, problem: RolloutProblem) -> float:
        """J at a held stiffness (3,) on ``problem``'s tick, for the check that both
        formulations agree."""
        return float(self._cost(np.asarray(stiffness)[self._idx], self._params(problem)))

    def solve(self, problem: RolloutProblem) -> tuple[Vector, float]:
        """The optimal stiffness (3,) of ``problem``'s tick from its warm start
        (``J_STIFFNESS0``), and its cost."""
        warm = problem.joint[J_STIFFNESS0]
        p = self._params(problem)
        sol = self._solver(x0=warm[self._idx], p=p, lbx=0.0, ubx=self.stiffness_max)
        out = np.zeros(3)
        out[self._idx] = np.asarray(sol["x"]).ravel()
        return out, float(sol["f"])
