"""Classical fourth-order Runge-Kutta, the tableau of seed 000 (c = 0, 1/2, 1/2, 1).

One small function rather than SciPy's ``solve_ivp``: the simulator takes a fixed step between
control ticks (zero-order hold on the robot torque), and a fixed-step RK4 is several times
cheaper per step than re-entering an adaptive solver. ``solve_ivp`` stays the reference in tests.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

State = NDArray[np.float64]
Derivative = Callable[[float, State], State]


def rk4_step(f: Derivative, t: float, x: State, h: float) -> State:
    """Advance ``x' = f(t, x)`` by one step ``h`` (same units as ``t``)."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
    k4 = f(t + h, x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_integrate(f: Derivative, t0: float, x0: State, h: float, steps: int) -> State:
    """``steps`` RK4 steps of size ``h`` from ``(t0, x0)``; returns the final state."""
    x = np.asarray(x0, dtype=float)
    t = t0
    for _ in range(steps):
        x = rk4_step(f, t, x, h)
        t += h
    return x
