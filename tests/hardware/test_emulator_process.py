"""The drive emulator in its own process, on the ``exotutor-unix`` bus that crosses processes.

Real processes, real python-can and canopen on both sides; nothing is mocked. Each test uses
a private socket directory, and checks that no hub or emulator outlives it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from controller.cli.hardware import can_check
from controller.hardware.emulator_process import EmulatedCanPlant, EmulatorProcess, EmulatorSpec
from controller.hardware.settings import CanSettings
from controller.hardware.unixcan import UnixCanBus, socket_path
from controller.runtime.plant import PlantError
from controller.system.setup import SimulationSetup

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def _gone(pid: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        with contextlib.suppress(ChildProcessError):
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        time.sleep(0.05)
    return False


@pytest.fixture
def can_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private socket directory (short: a Unix socket path holds 107 bytes); afterwards
    every hub must have left (its socket removed)."""
    path = Path(tempfile.mkdtemp(prefix="exo-can-"))
    monkeypatch.setenv("EXOTUTOR_CAN_DIR", str(path))
    try:
        yield path
        deadline = time.monotonic() + 5.0
        while list(path.glob("*.sock")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not list(path.glob("*.sock")), "a hub outlived its buses"
        assert not list(path.glob("*.lock")), "a hub's start left its lock file"
    finally:
        shutil.rmtree(path, ignore_errors=True)


ECHO = textwrap.dedent(
    """
    import sys, can
    bus = can.Bus(interface="exotutor-unix", channel=sys.argv[1])
    print("up", flush=True)
    for _ in range(int(sys.argv[2])):
        msg = bus.recv(10.0)
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                             is_extended_id=False))
    bus.shutdown()
    """
)


def test_the_bus_plugin_carries_frames_between_processes_in_order(can_dir: Path) -> None:
    channel = f"echo-{uuid.uuid4().hex[:6]}"
    n = 50
    bus = can.Bus(interface="exotutor-unix", channel=channel)  # the entry point resolves it
    echo = subprocess.Popen(
        [sys.executable, "-c", ECHO, channel, str(n)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert echo.stdout is not None and echo.stdout.readline().strip() == "up"
        for k in range(n):
            bus.send(can.Message(arbitration_id=0x200, data=k.to_bytes(2, "little"), dlc=2))
        got = [bus.recv(10.0) for _ in range(n)]
        assert echo.wait(20) == 0
    finally:
        bus.shutdown()
        if echo.poll() is None:
            echo.kill()
    assert all(m is not None and m.arbitration_id == 0x201 for m in got)
    assert [int.from_bytes(m.data, "little") for m in got if m is not None] == list(range(n))
    assert socket_path(channel).parent == can_dir


def test_a_bus_can_host_its_channel_hub_for_other_processes(can_dir: Path) -> None:
    channel = f"host-{uuid.uuid4().hex[:6]}"
    host = UnixCanBus(channel=channel, hub=True)  # the emulator's way: no hub process
    try:
        sniffer = can.Bus(interface="exotutor-unix", channel=channel)
        echo = subprocess.Popen(
            [sys.executable, "-c", ECHO, channel, "3"], stdout=subprocess.PIPE, text=True
        )
        try:
            assert echo.stdout is not None and echo.stdout.readline().strip() == "up"
            assert host.recv(0.5) is None  # its reads accept the newcomers (nothing was sent)
            host.send_many([can.Message(arbitration_id=0x80 + k, data=b"") for k in range(3)])
            back = [host.recv(10.0) for _ in range(3)]
            assert echo.wait(20) == 0
            heard = [sniffer.recv(5.0) for _ in range(6)]  # both directions reach a third node
        finally:
            sniffer.shutdown()
            if echo.poll() is None:
                echo.kill()
    finally:
        host.shutdown()
    assert [m.arbitration_id for m in back if m is not None] == [0x81, 0x82, 0x83]
    assert sorted(m.arbitration_id for m in heard if m is not None) == [
        0x80,
        0x81,
        0x81,
        0x82,
        0x82,
        0x83,
    ]
    assert not socket_path(channel).exists()


def test_a_bus_does_not_hear_itself_unless_asked(can_dir: Path) -> None:
    a = can.Bus(interface="exotutor-unix", channel="own")
    b = can.Bus(interface="exotutor-unix", channel="own", receive_own_messages=True)
    try:
        a.send(can.Message(arbitration_id=0x80, data=b""))
        b.send(can.Message(arbitration_id=0x81, data=b"\x01"))
        heard = a.recv(1.0)
        assert heard is not None and heard.arbitration_id == 0x81 and heard.data == b"\x01"
        ids = sorted(m.arbitration_id for m in (b.recv(1.0), b.recv(1.0)) if m is not None)
        assert ids == [0x80, 0x81]
        assert a.recv(0.05) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_the_can_emulator_plant_runs_its_drive_in_a_child_process(can_dir: Path) -> None:
    plant = EmulatedCanPlant(SimulationSetup(seed=3), record=True, tpdo_timeout_s=0.5)
    child = plant.emulator.pid
    assert child != os.getpid()
    with plant:
        first = plant.start()
        q = [first.state.q_rad]
        for _ in range(5):
            m = plant.step([0.0, 2.0, 0.0])
            q.append(m.state.q_rad)
        assert abs(m.tau_nm[1] - 2.0) < 0.026  # the drive's torque actual, quantised
    # The passive hip and ankle came over the bus too (the emulator's encoder frames).
    assert np.isfinite(np.array(q)).all()
    assert len({round(float(x[0]), 9) for x in q}) > 1
    assert plant.emulator.syncs == 6
    assert plant.log is not None and plant.log.array("q", 1).shape[2] == 3
    assert _gone(child, 5.0)


PARENT = textwrap.dedent(
    """
    import sys, time
    from controller.hardware.emulator_process import EmulatorProcess, EmulatorSpec
    from controller.hardware.settings import CanSettings
    from controller.system.setup import SimulationSetup
    proc = EmulatorProcess(EmulatorSpec(SimulationSetup(),
        CanSettings(interface="exotutor-unix", channel=sys.argv[1])))
    proc.wait_ready()
    print(proc.pid, flush=True)
    time.sleep(60)
    """
)


def test_the_emulator_dies_with_its_parent(can_dir: Path) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, f"orphan-{uuid.uuid4().hex[:6]}"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        os.kill(child, 0)  # running
        parent.kill()  # no clean-up of any kind
        parent.wait(10)
        assert _gone(child, 5.0), "the emulator outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_an_emulator_that_fails_to_start_says_why(can_dir: Path) -> None:
    spec = EmulatorSpec(SimulationSetup(), CanSettings(interface="no-such-bus", channel="x"))
    proc = EmulatorProcess(spec)
    try:
        with pytest.raises(PlantError, match="no-such-bus"):
            proc.wait_ready(60.0)
    finally:
        proc.close()
    assert _gone(proc.pid, 5.0)


def _emulate(channel: str, node_id: int, *extra: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [EXE, "emulate-drive", "--channel", channel, "--node-id", str(node_id), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "ready" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


def test_emulate_drive_is_a_drive_on_the_bus_until_sigterm(can_dir: Path) -> None:
    channel = f"cli-{uuid.uuid4().hex[:6]}"
    emulator = _emulate(channel, 7)
    try:
        found = can_check("exotutor-unix", channel, 7)
        assert found["device_name"] == "EPOS4"
        assert found["state_reached"] == "OPERATION ENABLED"
        assert found["state_after"] == "SWITCH ON DISABLED"
        emulator.send_signal(signal.SIGTERM)
        out, _ = emulator.communicate(timeout=20)
        assert emulator.returncode == 0 and "stopped after" in out
    finally:
        if emulator.poll() is None:
            emulator.kill()


def test_emulate_drive_injects_a_fault(can_dir: Path) -> None:
    channel = f"fault-{uuid.uuid4().hex[:6]}"
    emulator = _emulate(channel, 4, "--fault", "persistent-fault:0x2310")
    try:
        with pytest.raises(PlantError, match=r"FAULT|0x2310|fault"):
            can_check("exotutor-unix", channel, 4)
    finally:
        emulator.terminate()
        emulator.communicate(timeout=20)
    bad = subprocess.run(
        [EXE, "emulate-drive", "--fault", "melt", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode != 0 and "drop-tpdos" in bad.stderr


def test_can_check_emulate_starts_the_drive_in_a_child(can_dir: Path) -> None:
    found = can_check("exotutor-unix", f"chk-{uuid.uuid4().hex[:6]}", 9, emulate=True)
    assert found["node_id"] == 9 and found["state_reached"] == "OPERATION ENABLED"
