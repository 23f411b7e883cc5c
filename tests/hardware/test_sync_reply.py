"""The emulator's SYNC answer armed on the ``exotutor-unix`` bus, and what it must not change:
the closed loop through the emulator in its own process equals the simulated plant (up to the
drive's quantisation), every SYNC answered once."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from controller.hardware.emulator_process import EmulatedCanPlant
from controller.hardware.unixcan import UnixCanBus
from controller.runtime.plant import Plant
from controller.runtime.sim_plant import SimPlant
from controller.system.setup import SimulationSetup


@pytest.fixture
def can_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="exo-reply-"))
    monkeypatch.setenv("EXOTUTOR_CAN_DIR", str(path))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def test_an_armed_reply_answers_its_trigger_once(can_dir: Path) -> None:
    drive = UnixCanBus(channel="reply", hub=True)
    host = can.Bus(interface="exotutor-unix", channel="reply")
    try:
        tpdo = [can.Message(arbitration_id=0x181, data=b"\x27\x00", is_extended_id=False)]
        drive.arm_reply(0x080, tpdo)
        host.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
        seen = drive.recv(1.0)
        assert seen is not None and seen.arbitration_id == 0x701
        assert host.recv(0.05) is None  # not the trigger: no answer
        assert not drive.take_replied()
        host.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        seen = drive.recv(1.0)  # answers on reading, then hands the SYNC on as ever
        assert seen is not None and seen.arbitration_id == 0x080
        answer = host.recv(1.0)
        assert answer is not None and answer.arbitration_id == 0x181 and answer.data == b"\x27\x00"
        assert drive.take_replied() and not drive.take_replied()
        host.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        assert drive.recv(1.0) is not None
        assert host.recv(0.05) is None  # once only
        drive.arm_reply(0x080, tpdo)
        drive.arm_reply(0x080, None)  # disarmed
        host.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        assert drive.recv(1.0) is not None
        assert host.recv(0.05) is None and not drive.take_replied()
    finally:
        host.shutdown()
        drive.shutdown()


def _closed_loop(plant: Plant, ticks: int) -> np.ndarray:
    rows = []
    plant.start()
    try:
        for k in range(ticks):
            m = plant.step(np.array([0.0, 5.0 * np.sin(k / 20.0), 0.0]))
            rows.append(np.concatenate([m.state.q_rad, m.tau_nm]))
    finally:
        plant.stop()
    return np.array(rows)


def test_the_emulated_drive_in_its_process_gives_the_simulated_plant(can_dir: Path) -> None:
    setup = SimulationSetup(seed=5)
    plant = EmulatedCanPlant(setup, tpdo_timeout_s=0.5)
    can_rows = _closed_loop(plant, 150)
    sim_rows = _closed_loop(SimPlant(setup), 150)
    assert plant.emulator.syncs == 151  # the first sample, then one SYNC per tick
    # Encoder increments and 1/1000 of the rated torque apart, not a period (a stale answer).
    np.testing.assert_allclose(can_rows[:, :3], sim_rows[:, :3], atol=np.radians(0.02))
    np.testing.assert_allclose(can_rows[:, 4], sim_rows[:, 4], atol=0.05)
    assert np.ptp(sim_rows[:, 1]) > np.radians(5.0)  # the leg moved
