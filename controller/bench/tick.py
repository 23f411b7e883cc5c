"""The cost of one MPC control tick (estimator + MPC + impedance law), against SciPy and CasADi.

Used by ``exotutor bench tick`` and ``python -m benchmarks``.

The ticks are those of a real closed-loop run (the simulator drives the MPC), so the states,
warm starts, estimates and the patient model the ``assist`` cost predicts with are realistic.
Each recorded tick's problem is solved again three ways, from the same warm start:

* ours, :func:`~controller.control.rollout.mpc_solve` (the whole solve in one compiled call);
* ``scipy.optimize.minimize`` (L-BFGS-B, bounds, the same compiled cost and gradient);
* CasADi (:mod:`controller.bench.casadi_mpc`: the same horizon, model, cost and bounds as a
  symbolic graph, SQP with qpOASES), when the optional ``bench`` extra is installed.

The speed-ups are ratios of medians measured in the same run (robust to a loaded machine);
the cost ratios (ours / theirs, median and p99) check that all reach the same optimum.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controller.control.mpc import StiffnessMPC, Vector
from controller.control.rollout import (
    J_ACTIVE,
    J_STIFFNESS0,
    N_OUT,
    S_STIFFNESS_MAX,
    RolloutProblem,
    constant_stiffness_cost_and_gradient,
    mpc_solve,
)
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import ReferenceSample
from controller.sim.simulator import Simulator
from controller.system.patient import Patient
from controller.system.setup import SimulationSetup
from controller.types import JointState

_PROBLEMS = 400
"""Ticks whose problems are solved again by the baselines."""


class _TimedMPC(StiffnessMPC):
    """The MPC with a stopwatch around each tick and a copy of each tick's problem."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.tick_s: list[float] = []
        self.problems: list[RolloutProblem] = []

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        started = time.perf_counter()
        tau = super().step(state, reference, dt_s)
        self.tick_s.append(time.perf_counter() - started)
        if len(self.problems) < _PROBLEMS:  # the inputs the tick's solve was given
            self.problems.append(RolloutProblem(*(a.copy() for a in self.problem)))
        return tau


def bench_tick(steps: int = 20, joints: str = "knee") -> dict[str, float]:
    """p50/p99 of a whole tick and of the MPC's solve; the SciPy and CasADi baselines on the
    same problems, the speed-ups against them and the cost ratios."""
    from controller.bench import casadi_mpc

    exo = Exoskeleton.named(joints)
    setup = SimulationSetup(
        exoskeleton=exo, patient=Patient.from_preset("healthy", "passive"), seed=3
    )
    mpc = _TimedMPC()
    Simulator(setup, mpc).run(steps)
    if not mpc.problems:
        raise RuntimeError("bench_tick: the simulator did not run the MPC")
    active = np.flatnonzero(mpc.problems[0].joint[J_ACTIVE])
    k_max = float(mpc.problems[0].scalar[S_STIFFNESS_MAX])
    casadi = None
    if casadi_mpc.available():
        casadi = casadi_mpc.CasadiStiffnessProblem(mpc.problems[0])
    out = np.zeros((N_OUT, 3))
    ours_s, base_s, cas_s, ratios, cas_ratios = [], [], [], [], []
    for problem in mpc.problems:  # the tick's rate limit in force: J is the optimum's anyway
        started = time.perf_counter()
        cost, _, _ = mpc_solve(problem, out)
        ours_s.append(time.perf_counter() - started)

        def fun(x: Vector, problem: RolloutProblem = problem) -> tuple[float, Vector]:
            full = np.zeros(3)
            full[active] = x
            c, _, _, g = constant_stiffness_cost_and_gradient(problem, full)
            return c, g[active]

        started = time.perf_counter()
        ref = minimize(
            fun, problem.joint[J_STIFFNESS0][active], jac=True, method="L-BFGS-B",
            bounds=[(0.0, k_max)] * len(active),
        )  # fmt: skip
        base_s.append(time.perf_counter() - started)
        ratios.append(cost / max(ref.fun, 1e-12))
        if casadi is not None:
            started = time.perf_counter()
            _, cas_cost = casadi.solve(problem)
            cas_s.append(time.perf_counter() - started)
            cas_ratios.append(cost / max(cas_cost, 1e-12))
    tick = np.array(mpc.tick_s[50:]) * 1e6  # skip the first ticks (compilation, warm-up)
    ours = np.array(ours_s) * 1e6
    base = np.array(base_s) * 1e6
    result = {
        "tick_p50_us": float(np.percentile(tick, 50)),
        "tick_p99_us": float(np.percentile(tick, 99)),
        "mpc_p50_us": float(np.percentile(ours, 50)),
        "mpc_p99_us": float(np.percentile(ours, 99)),
        "baseline_p50_us": float(np.percentile(base, 50)),
        "speedup": float(np.percentile(base, 50) / np.percentile(ours, 50)),
        "cost_ratio": float(np.median(ratios)),
        "cost_ratio_p99": float(np.percentile(ratios, 99)),
        "ticks": float(len(tick)),
    }
    if cas_s:
        cas = np.array(cas_s) * 1e6
        result |= {
            "casadi_p50_us": float(np.percentile(cas, 50)),
            "casadi_speedup": float(np.percentile(cas, 50) / np.percentile(ours, 50)),
            "casadi_cost_ratio": float(np.median(cas_ratios)),
            "casadi_cost_ratio_p99": float(np.percentile(cas_ratios, 99)),
        }
    return result
