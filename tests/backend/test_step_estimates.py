"""The patient's impedance of each step, estimated in the server's worker process
(:mod:`backend.estimates`): the same numbers as in-process, stored with each live step, and
made here where the worker is gone."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from backend import estimates
from backend.devserver import LiveServer
from controller.control.base import make_controller
from controller.estimation.impedance_ls import StepImpedanceEstimate, estimate_step_impedance
from controller.model.exoskeleton import Exoskeleton
from controller.sim.simulator import Simulator
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

from .conftest import new_patient, new_session, start_running


def _records(preset_seed: int, steps: int = 2) -> tuple[list[StepRecord], Simulator]:
    setup = SimulationSetup(seed=preset_seed)
    simulator = Simulator(setup, make_controller("fixed"))
    result = simulator.run(steps)
    records = [
        StepRecord(
            index=i,
            t_s=result.t_s[i],
            phase=result.phase,
            subphase=result.subphase,
            q_rad=result.q_measured_rad[i],
            qd_rad_s=result.qd_measured_rad_s[i],
            q_desired_rad=result.q_desired_rad,
            tau_robot_nm=result.tau_robot_nm[i],
        )
        for i in range(steps)
    ]
    return records, simulator


def _in_worker(record: StepRecord, simulator: Simulator) -> StepImpedanceEstimate | None:
    got: list[StepImpedanceEstimate | None] = []
    done = threading.Event()

    def store(est: StepImpedanceEstimate | None) -> None:
        got.append(est)
        done.set()

    estimates.estimate_step(record, simulator.leg.model, simulator.setup.exoskeleton, store)
    assert done.wait(120.0), "the worker gave no answer"
    return got[0]


@pytest.mark.parametrize("seed", [0, 7])
def test_the_worker_estimates_what_this_process_would(seed: int) -> None:
    records, simulator = _records(seed)
    exo: Exoskeleton = simulator.setup.exoskeleton
    try:
        for record in records:
            here = estimate_step_impedance(record, simulator.leg.model, exo)
            there = _in_worker(record, simulator)
            assert there is not None
            np.testing.assert_array_equal(there.stiffness_nm_per_rad, here.stiffness_nm_per_rad)
            np.testing.assert_array_equal(there.damping_nms_per_rad, here.damping_nms_per_rad)
    finally:
        estimates.shutdown_estimators()


def test_a_dead_worker_is_replaced_by_an_estimate_here() -> None:
    records, simulator = _records(3, steps=1)
    try:
        assert _in_worker(records[0], simulator) is not None  # the worker is up
        pool = estimates._workers()
        for pid in list(pool._processes):  # the worker dies (killed by the OS, say)
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
        again = _in_worker(records[0], simulator)
        assert again is not None
        here = estimate_step_impedance(records[0], simulator.leg.model, simulator.setup.exoskeleton)
        np.testing.assert_array_equal(again.stiffness_nm_per_rad, here.stiffness_nm_per_rad)
        assert _in_worker(records[0], simulator) is not None  # and a fresh worker after it
        assert estimates._workers() is not pool
    finally:
        estimates.shutdown_estimators()


def test_a_live_session_stores_an_estimate_with_its_steps(live_server: LiveServer) -> None:
    with live_server.client("thera") as api:
        sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
        start_running(api, sid)
        time.sleep(4.0)  # a few steps
        api.post(f"/api/sessions/{sid}/stop").raise_for_status()
        r = api.get(f"/api/sessions/{sid}/suggestion")
        assert r.status_code == 200, r.text  # 409 "no per-step estimate" where none was stored
        estimated = r.json()["estimated"]
        assert estimated["steps"] >= 1
        assert "knee" in estimated["joints"], estimated  # the knee exoskeleton's joint
