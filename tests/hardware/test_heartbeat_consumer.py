"""A killed loop leaves no torque: the drive's own heartbeat consumer (0x1016) stops the joint.

When the host's loop process dies nothing sends SYNC, torque targets or the host's heartbeat
any more, and a real drive in cyclic torque mode would go on holding the last target. Its
heartbeat consumer watches the host's heartbeat (0x700 + host id); after the consumer time
(``can.host_heartbeat_timeout_ms``) without one it sends EMCY 0x8130 and applies its abort
connection option (0x6007): 1 fault, 2 disable voltage (the default), 3 quick stop.

Real processes on the ``exotutor-unix`` bus, as on an installation: the drive emulator runs in
a process of its own (this test's child, so that it outlives the loop as a drive on the bus
does), the loop process runs the CAN plant, and this test listens on the bus, kills the loop
process with SIGKILL (that process only), then reads the drive's state by SDO and plays a
rogue host (SYNCs) to see that the drive applies no torque after it (its torque actual is not
the test: a torque sensor also reads the mechanism's passive springs; the world's log of the
torque the drive held is).

With ``EXOTUTOR_HEARTBEAT_FIGURES=1`` (and ``pytest -s``) it prints the measured times.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import canopen
import numpy as np
import pytest

from controller.hardware.can_plant import load_object_dictionary
from controller.hardware.cia301 import EMCY_HEARTBEAT
from controller.hardware.cia402 import State402, decode_statusword
from controller.hardware.emulator_process import (
    ENCODER_COUNTS_PER_REV,
    EmulatorProcess,
    EmulatorSpec,
    encoder_cob_ids,
)
from controller.hardware.encoders import BusEncoder
from controller.hardware.settings import CanSettings
from controller.hardware.unixcan import INTERFACE
from controller.runtime.commands import Start
from controller.runtime.loop_process import LoopConfig, LoopProcess
from controller.runtime.safety import SafetyLimits
from controller.system.setup import SimulationSetup

STOPPED_BY_OPTION = {
    2: State402.SWITCH_ON_DISABLED,  # disable voltage: the installation's default
    1: State402.FAULT,
    3: State402.QUICK_STOP_ACTIVE,
}
ROGUE_SYNCS = 5
"""SYNCs this test sends after the drive stopped (the first runs the period the dead host's
last torque target was for: the emulator advances its world only at a SYNC)."""
STALE_TICKS = 100
"""Late measurements tolerated before a stop: a loaded test machine must not stop the loop
before the kill (the drive's stop is what this test is about)."""
LOOP_RT_PRIORITY = 50
"""SCHED_FIFO for the loop where allowed (an installation's setting): on a loaded machine a
normal-priority host can stall longer than the drive's consumer time before the kill."""
JITTER_S = 0.03
"""How much earlier than the drive this test may hear a heartbeat (both listen to one hub)."""
GROSS_S = 3.0
"""A gross-stall bound, not a timing goal: the figures are printed, the bound only catches a
drive that never acts."""


@pytest.fixture
def can_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private socket directory for the bus's hub (a Unix socket path holds 107 bytes)."""
    path = Path(tempfile.mkdtemp(prefix="exo-hb-"))
    monkeypatch.setenv("EXOTUTOR_CAN_DIR", str(path))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


class _Listener:
    """The bus as this test hears it: when the host's heartbeats and the drive's EMCYs came."""

    def __init__(self, network: canopen.Network, settings: CanSettings, node_id: int) -> None:
        self.heartbeats: list[float] = []
        self.emcys: list[tuple[float, int]] = []
        self._lock = threading.Lock()
        network.subscribe(0x700 + settings.host_node_id, self._on_heartbeat)
        network.subscribe(0x80 + node_id, self._on_emcy)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.heartbeats.append(time.monotonic())

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        code = int.from_bytes(bytes(data[:2]), "little")
        with self._lock:
            self.emcys.append((time.monotonic(), code))

    def last_heartbeat_before(self, t: float) -> float:
        with self._lock:
            return max(h for h in self.heartbeats if h <= t)

    def first_emcy(self, timeout_s: float) -> tuple[float, int] | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self.emcys:
                    return self.emcys[0]
            time.sleep(0.005)
        return None


@pytest.mark.parametrize(
    ("option", "consumer_ms"),
    [(2, CanSettings().host_heartbeat_timeout_ms), (1, 400), (3, 400)],
    ids=["disable-voltage-default", "fault-400ms", "quick-stop-400ms"],
)
def test_a_killed_loop_leaves_the_drive_stopped_within_its_consumer_time(
    can_dir: Path, option: int, consumer_ms: int
) -> None:
    channel = f"hb-{uuid.uuid4().hex[:8]}"
    settings = CanSettings(
        interface=INTERFACE,
        channel=channel,
        abort_connection_option=option,
        host_heartbeat_timeout_ms=consumer_ms,
    )
    setup = SimulationSetup(seed=5)
    node_id = settings.node_ids["knee"]
    cob_ids = encoder_cob_ids(setup, settings)
    emulator = EmulatorProcess(
        EmulatorSpec(setup, settings, record=True, bus_encoders=cob_ids, host_bus=True)
    )
    emulator.wait_ready()
    network = canopen.Network()
    loop: LoopProcess | None = None
    try:
        network.connect(interface=INTERFACE, channel=channel)
        listener = _Listener(network, settings, node_id)
        encoders = {j: BusEncoder(cob, ENCODER_COUNTS_PER_REV) for j, cob in cob_ids.items()}
        config = LoopConfig(
            setup=setup,
            plant="can",
            plant_options={"settings": settings, "encoders": encoders},
            controller="fixed",
            safety=SafetyLimits(stale_ticks=STALE_TICKS),
            realtime_priority=LOOP_RT_PRIORITY,
        )
        loop = LoopProcess(config, start_timeout_s=180.0)
        loop.start()
        assert loop.command(Start()).ok
        deadline = time.monotonic() + 30.0
        while loop.status().tick < 200 and time.monotonic() < deadline:
            time.sleep(0.02)
        status = loop.status()
        assert not listener.emcys, (
            f"the host stalled for more than the consumer time ({consumer_ms} ms) before the "
            f"kill: is the machine overloaded? {status}"
        )
        assert status.tick >= 200 and status.safety_state == "ok", status
        assert loop.pid is not None
        os.kill(loop.pid, signal.SIGKILL)  # the loop process only: the drive lives on
        killed_at = time.monotonic()
        emcy = listener.first_emcy(GROSS_S)
        assert emcy is not None, "the drive did not notice the host's death"
        emcy_at, code = emcy
        assert code == EMCY_HEARTBEAT
        silent_s = emcy_at - listener.last_heartbeat_before(killed_at)
        consumer_s = settings.host_heartbeat_timeout_ms / 1000.0
        assert silent_s >= consumer_s - JITTER_S  # it waited its consumer time, not less
        if os.environ.get("EXOTUTOR_HEARTBEAT_FIGURES"):
            print(
                f"\nabort option {option}: EMCY {silent_s * 1000:.0f} ms after the host's last "
                f"heartbeat ({emcy_at - killed_at:.3f} s after the kill; consumer time "
                f"{settings.host_heartbeat_timeout_ms} ms, host heartbeat "
                f"{settings.host_heartbeat_ms} ms)"
            )

        drive = canopen.RemoteNode(node_id, load_object_dictionary(settings, node_id))
        network.add_node(drive)
        state = decode_statusword(int.from_bytes(drive.sdo.upload(0x6041, 0), "little"))
        assert state is STOPPED_BY_OPTION[option]
        # A rogue host's SYNCs: the drive stays stopped, and the world it drives (the emulator's
        # hidden truth, handed back at close) gets no torque from it for those periods.
        for _ in range(ROGUE_SYNCS):
            network.send_message(0x80, b"")
            time.sleep(0.02)
        time.sleep(0.1)
        state = decode_statusword(int.from_bytes(drive.sdo.upload(0x6041, 0), "little"))
        assert state is STOPPED_BY_OPTION[option]
    finally:
        if loop is not None:
            loop.close()
        network.disconnect()
        emulator.close()
    assert emulator.log is not None
    knee = 1
    q = np.concatenate([step["q"] for step in emulator.log.steps])
    held = np.concatenate([step["tau_cmd"] for step in emulator.log.steps])[:, knee]
    periods = int(np.flatnonzero(np.any(q != 0.0, axis=1))[-1]) + 1  # the rest: not run
    assert np.max(np.abs(held[: periods - ROGUE_SYNCS])) > 0.1  # it did push before the kill
    assert np.all(held[periods - ROGUE_SYNCS + 1 : periods] == 0.0)
