"""Closed-form forward dynamics against the textbook numpy path (build H, C, G; solve)."""

from __future__ import annotations

import timeit

import numpy as np

from controller.model.anthropometry import ExoskeletonLinks, Subject, leg_parameters
from controller.model.dynamics import LegModel


def bench_forward_dynamics(number: int = 20_000) -> dict[str, float]:
    leg = LegModel(leg_parameters(Subject(), ExoskeletonLinks()))
    q = np.array([-1.2, -0.6, 1.4])
    qd = np.array([1.0, -3.0, 2.0])
    tau = np.array([5.0, -2.0, 1.0])

    def baseline() -> np.ndarray:
        return np.linalg.solve(leg.inertia(q), tau - leg.coriolis(q, qd) @ qd - leg.gravity(q))

    np.testing.assert_allclose(leg.forward_dynamics(q, qd, tau), baseline(), rtol=1e-10)
    ours = min(timeit.repeat(lambda: leg.forward_dynamics(q, qd, tau), number=number, repeat=5))
    base = min(timeit.repeat(baseline, number=number, repeat=5))
    return {
        "closed_form_us": ours / number * 1e6,
        "numpy_solve_baseline_us": base / number * 1e6,
        "speedup": base / ours,
    }
