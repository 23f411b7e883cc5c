"""The cost of one MPC control tick (estimator + MPC + impedance law), against SciPy.

Used by ``exotutor bench tick`` and ``python -m benchmarks``.

The ticks are those of a real closed-loop run (the simulator drives the MPC), so the states,
warm starts and estimates are realistic. For each recorded tick the same optimisation problem
is solved again by ``scipy.optimize.minimize`` (L-BFGS-B, bounds, the same compiled cost and
gradient), from the same warm start: the baseline of the speed-up, and the check that both
reach the same cost.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.optimize import minimize

from controller.control.mpc import StiffnessMPC, Vector
from controller.control.rollout import (
    constant_stiffness_cost_and_gradient,
    projected_gradient_descent,
)
from controller.model.conventions import OFFSET_RAD
from controller.model.exoskeleton import Exoskeleton
from controller.model.gait import ReferenceSample
from controller.sim.patient import Patient
from controller.sim.simulator import SimulationSetup, Simulator
from controller.types import JointState


class _TimedMPC(StiffnessMPC):
    """The MPC with a stopwatch around each tick and a copy of each tick's problem."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.tick_s: list[float] = []
        self.problems: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> Vector:
        before = self._stiffness.copy()
        started = time.perf_counter()
        tau = super().step(state, reference, dt_s)
        self.tick_s.append(time.perf_counter() - started)
        if len(self.problems) < 400 and self.explanation is not None:
            ctx = self.context
            if ctx is None:  # super().step() has already refused an unattached controller
                raise RuntimeError("_TimedMPC.step: attach() the controller to a system first")
            phase = reference.phase + np.arange(self.params.horizon + 1) * (
                dt_s / ctx.gait.stride_time_s
            )
            q_ref, _, _ = ctx.gait.sample_many(np.minimum(phase, 1.0 - 1e-9))
            x0 = np.concatenate([state.q_rad, state.qd_rad_s])
            self.problems.append((x0, q_ref, before, self.explanation.patient_torque_estimate_nm))
        return tau


def bench_tick(steps: int = 20, joints: str = "knee") -> dict[str, float]:
    """p50/p99 of a whole tick and of the MPC alone, the SciPy baseline, speed-up, cost ratio."""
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
    common = (
        exo.active_mask, mpc._damping, mpc._passive_k, mpc._passive_b, OFFSET_RAD,
    )  # fmt: skip
    weights = (mpc._alpha, mpc._beta, setup.dt_s, p.substeps)
    ours_s, base_s, ratios = [], [], []
    for x0, q_ref, warm, tau_hat in mpc.problems:
        started = time.perf_counter()
        _, cost, _, _ = projected_gradient_descent(
            k, x0, q_ref, warm, p.stiffness_max_nm_per_rad, *common, tau_hat, *weights,
            p.learning_rate, p.iterations, 0.01,
        )  # fmt: skip
        ours_s.append(time.perf_counter() - started)
        active = np.flatnonzero(exo.active_mask)

        def fun(
            x: np.ndarray, x0=x0, q_ref=q_ref, tau_hat=tau_hat, active=active
        ) -> tuple[float, np.ndarray]:
            full = np.zeros(3)
            full[active] = x
            c, _, _, g = constant_stiffness_cost_and_gradient(
                k, x0, q_ref, full, *common, tau_hat, *weights, 0.01
            )
            return c, g[active]

        started = time.perf_counter()
        ref = minimize(
            fun, warm[active], jac=True, method="L-BFGS-B",
            bounds=[(0.0, p.stiffness_max_nm_per_rad)] * len(active),
        )  # fmt: skip
        base_s.append(time.perf_counter() - started)
        ratios.append(cost / max(ref.fun, 1e-12))
    tick = np.array(mpc.tick_s[50:]) * 1e6  # skip the first ticks (compilation, warm-up)
    ours = np.array(ours_s) * 1e6
    base = np.array(base_s) * 1e6
    return {
        "tick_p50_us": float(np.percentile(tick, 50)),
        "tick_p99_us": float(np.percentile(tick, 99)),
        "mpc_p50_us": float(np.percentile(ours, 50)),
        "baseline_p50_us": float(np.percentile(base, 50)),
        "speedup": float(np.percentile(base, 50) / np.percentile(ours, 50)),
        "cost_ratio": float(np.median(ratios)),
        "cost_ratio_p99": float(np.percentile(ratios, 99)),
        "ticks": float(len(tick)),
    }
