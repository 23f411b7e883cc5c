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
from controller.control.rollout import constant_stiffness_cost_and_gradient, mpc_solve
from controller.model.conventions import OFFSET_RAD
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import ReferenceSample
from controller.sim.patient import Patient
from controller.sim.simulator import SimulationSetup, Simulator
from controller.types import JointState

_PROBLEMS = 400
"""Ticks whose problems are solved again by the baselines."""
_DELTA = 0.01
"""The MPC's finite-difference step (N m/rad), as in :meth:`StiffnessMPC.step`."""


class _TimedMPC(StiffnessMPC):
    """The MPC with a stopwatch around each tick and a copy of each tick's problem."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.tick_s: list[float] = []
        self.problems: list[tuple[Vector, ...]] = []

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        before = self._stiffness.copy()
        started = time.perf_counter()
        tau = super().step(state, reference, dt_s)
        self.tick_s.append(time.perf_counter() - started)
        if len(self.problems) < _PROBLEMS:  # the inputs the tick's solve was given
            self.problems.append(
                (
                    self._x0.copy(), self._q_ref.copy(), before, self._held.copy(),
                    self._user_k.copy(), self._user_b.copy(), self._q_desired.copy(),
                )
            )  # fmt: skip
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
    p = mpc.params
    if mpc.context is None:
        raise RuntimeError("bench_tick: the simulator did not attach the MPC to the system")
    k = np.ascontiguousarray(mpc.context.model.constants)
    mode, tol = mpc._effort_mode, mpc._tolerance_rad
    common = (exo.active_mask, mpc._damping, mpc._passive_k, mpc._passive_b, OFFSET_RAD)
    weights = (mpc._alpha, mpc._beta, setup.dt_s, p.substeps)
    max_change = p.stiffness_rate_limit_nm_per_rad_s * setup.dt_s  # as the tick: J is the optimum's
    active = np.flatnonzero(exo.active_mask)
    casadi = None
    if casadi_mpc.available():
        casadi = casadi_mpc.CasadiStiffnessProblem(
            k, p.horizon, setup.dt_s, p.substeps, exo.active_mask, *common[1:], *weights[:2],
            mode, tol, p.stiffness_max_nm_per_rad,
        )  # fmt: skip
    out = np.zeros((6, 3))
    ours_s, base_s, cas_s, ratios, cas_ratios = [], [], [], [], []
    for x0, q_ref, warm, held, user_k, user_b, q_des in mpc.problems:
        started = time.perf_counter()
        cost, _, _ = mpc_solve(
            k, x0, q_ref, warm, p.stiffness_max_nm_per_rad, *common, held, *weights,
            p.learning_rate, p.iterations, _DELTA, mode, tol, user_k, user_b, max_change,
            q_des, out,
        )  # fmt: skip
        ours_s.append(time.perf_counter() - started)

        def fun(
            x: Vector, x0: Vector = x0, q_ref: Vector = q_ref, held: Vector = held,
            user_k: Vector = user_k, user_b: Vector = user_b,
        ) -> tuple[float, Vector]:  # fmt: skip
            full = np.zeros(3)
            full[active] = x
            c, _, _, g = constant_stiffness_cost_and_gradient(
                k, x0, q_ref, full, *common, held, *weights, _DELTA, mode, tol, user_k, user_b
            )
            return c, g[active]

        started = time.perf_counter()
        ref = minimize(
            fun, warm[active], jac=True, method="L-BFGS-B",
            bounds=[(0.0, p.stiffness_max_nm_per_rad)] * len(active),
        )  # fmt: skip
        base_s.append(time.perf_counter() - started)
        ratios.append(cost / max(ref.fun, 1e-12))
        if casadi is not None:
            started = time.perf_counter()
            _, cas_cost = casadi.solve(warm, x0, q_ref, held, user_k, user_b)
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
