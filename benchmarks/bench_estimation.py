"""The three patient-torque estimators side by side on the seed's Table 3 session.

At three encoder noise levels: the RMS error of each estimator's patient torque per joint (N m,
scored against the simulator's truth at the sample each estimate refers to, start-up transient
left out), and the ratio of the seed's Kalman filter and of the observer to our augmented
filter. Then the cost of one ``update`` per tick, against the seed's filter run in the same
process.
"""

from __future__ import annotations

import time
from pathlib import Path

from controller.estimation.impedance_ls import estimate_impedance, leg_model, torque_rms_error_nm
from controller.estimation.registry import ESTIMATORS, make_estimator
from controller.model.conventions import JOINTS
from controller.sim.scenario import load_scenario
from controller.sim.simulator import Simulator
from controller.system.result import SimulationResult

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "seed-table-3.toml"
NOISE_LEVELS_DEG = (0.005, 0.02, 0.08)
"""A good absolute encoder, the default, and a noisy one (degrees, one standard deviation)."""
BASELINE = "kalman"
OURS = "augmented"


def _session(noise_deg: float, steps: int) -> SimulationResult:
    sc = load_scenario(SCENARIO, {"steps": steps, "sensors": {"angle_noise_std_deg": noise_deg}})
    return Simulator(sc.setup, sc.make_controller()).run(sc.steps)


def _update_cost_us(result: SimulationResult, kind: str, repeat: int = 3) -> float:
    """Best-of-``repeat`` mean time of one ``update`` over the first step's ticks (us)."""
    est = make_estimator(kind, leg_model(result))
    q, qd, tau = result.q_measured_rad[0], result.qd_measured_rad_s[0], result.tau_robot_nm[0]
    dt = result.setup.dt_s
    best = float("inf")
    for _ in range(repeat):
        est.reset(q[0], qd[0])
        started = time.perf_counter()
        for k in range(1, q.shape[0]):
            est.update(q[k], qd[k], tau[k - 1], dt)
        best = min(best, (time.perf_counter() - started) / (q.shape[0] - 1))
    return best * 1e6


def bench_estimation(steps: int = 10) -> dict[str, float]:
    """Torque RMS error at three noise levels and per-tick cost of every estimator."""
    rows: dict[str, float] = {}
    for noise in NOISE_LEVELS_DEG:
        result = _session(noise, steps)
        rms = {
            kind: torque_rms_error_nm(result, estimate_impedance(result, kind))
            for kind in ESTIMATORS
        }
        for kind in ESTIMATORS:
            for i, joint in enumerate(JOINTS):
                rows[f"{noise:g} deg {kind:<9} {joint:<5} rms N m"] = float(rms[kind][i])
        for kind in ESTIMATORS:
            if kind != OURS:
                for i, joint in enumerate(JOINTS):
                    rows[f"{noise:g} deg {kind}/{OURS} {joint}"] = float(
                        rms[kind][i] / rms[OURS][i]
                    )
    result = _session(NOISE_LEVELS_DEG[1], 1)
    cost = {kind: _update_cost_us(result, kind) for kind in ESTIMATORS}
    for kind in ESTIMATORS:
        rows[f"{kind} update us/tick"] = cost[kind]
    for kind in ESTIMATORS:
        if kind != BASELINE:
            rows[f"{BASELINE}/{kind} cost"] = cost[BASELINE] / cost[kind]
    return rows
