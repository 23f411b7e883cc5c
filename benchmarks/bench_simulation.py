"""A default session of N steps: RK4 against real time and against SciPy's RK45 (same run)."""

from __future__ import annotations

import time

from controller.control.base import FixedImpedance
from controller.sim.simulator import Simulator
from controller.system.setup import SimulationSetup


def _timed_run(steps: int, **setup: object) -> tuple[float, float, float, int]:
    """(wall time, time simulated (the swings), walking time it stands for, control ticks)."""
    sim = Simulator(SimulationSetup(seed=1, **setup), FixedImpedance(30.0, 2.0))
    started = time.perf_counter()
    result = sim.run(steps)
    wall = time.perf_counter() - started
    return wall, result.simulated_time_s, result.walking_time_s, result.q_rad.shape[1] * steps


def bench_simulation(steps: int = 60) -> dict[str, float]:
    rk4_s, simulated_s, walking_s, ticks = _timed_run(steps)
    rsea_s, _, _, _ = _timed_run(steps, actuator="rsea")
    # The SciPy reference is slow: time a third of the steps and scale (per-step cost is flat).
    scipy_steps = max(1, steps // 3)
    scipy_s, _, _, _ = _timed_run(scipy_steps, integrator="scipy")
    scipy_s *= steps / scipy_steps
    return {
        "steps": float(steps),
        "walking_time_s": walking_s,
        "simulated_time_s": simulated_s,
        "rk4_wall_s": rk4_s,
        "real_time_factor": simulated_s / rk4_s,
        "rsea_wall_s": rsea_s,
        "scipy_rk45_wall_s (scaled)": scipy_s,
        "speedup_over_scipy": scipy_s / rk4_s,
        "ms_per_tick": rk4_s / ticks * 1e3,
    }
