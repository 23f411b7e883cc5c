"""The drive emulator in a process of its own, as a real drive is: on a bus, not in the loop.

In the loop's process the emulated drives' physics and their canopen threads took the
loop's GIL (docs/hardware.md: 1.3-4.9 % missed deadlines at 200 Hz, spurious
``stale_measurement`` stops), so a timing figure measured the emulator. Here the
:class:`~controller.hardware.emulator.DriveEmulator` runs in a child process on a bus that
crosses processes (``exotutor-unix``, :mod:`controller.hardware.unixcan`, or SocketCAN
``vcan``), and the loop process holds only what a real installation runs: the CAN plant.

* :func:`serve` — the emulator's main: bring the drives up, apply the injected faults,
  serve until told to stop (or the parent is gone), then report what it simulated.
  ``exotutor emulate-drive`` runs it in the foreground.
* :class:`EmulatorProcess` — the parent's handle: spawns ``python -m`` this module with a
  control pipe, waits for *ready*, and collects the report (SYNC count, the world's hidden
  truth) at close. The child dies with its parent: ``PR_SET_PDEATHSIG`` on Linux, and the
  pipe's end-of-file everywhere.
* :class:`EmulatedCanPlant` — the ``can-emulator`` plant: a :class:`CanPlant` connected to
  such a child, its passive joints read as :class:`~controller.hardware.encoders.BusEncoder`
  frames the child sends at each SYNC.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import uuid
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from controller.errors import ConfigError
from controller.hardware.can_plant import CanPlant
from controller.hardware.encoders import BusEncoder
from controller.hardware.settings import CanSettings
from controller.hardware.unixcan import INTERFACE as UNIX_INTERFACE
from controller.hardware.unixcan import UnixCanBus
from controller.hardware.unixcan_broker import raise_priority
from controller.model.conventions import JOINTS
from controller.runtime.plant import PlantConnectionError, PlantMeasurement
from controller.runtime.realtime import leave_loop_cpu
from controller.runtime.sim_plant import WorldLog
from controller.system.setup import SimulationSetup

LOG = logging.getLogger(__name__)

ENCODER_NODE_IDS: dict[str, int] = {"hip": 0x70, "knee": 0x71, "ankle": 0x72}
"""Node ids of the emulated passive-joint encoders (their frames: 0x180 + id)."""
ENCODER_COUNTS_PER_REV = 2**19
EMULATOR_RT_PRIORITY = 40
"""SCHED_FIFO priority of the emulator process where allowed: below the loop's default 50."""
READY_TIMEOUT_S = 60.0
CLOSE_TIMEOUT_S = 10.0
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True, slots=True)
class EmulatorSpec:
    """What the emulator process builds (picklable).

    Attributes:
        setup: the simulated patient and exoskeleton (active joints get drives).
        settings: the bus (interface, channel) and the drives (node ids, profile).
        record: keep the world's hidden truth and hand it back at close.
        faults: injections (:func:`parse_fault`), e.g. ``drop-tpdos:3@2.0``.
        bus_encoders: the passive joints' encoders report on the bus (joint -> CAN id).
        host_bus: on ``exotutor-unix``, host the channel's hub in the emulator's own bus
            (a private channel: a frame reaches the drive in one wake-up, not two).
    """

    setup: SimulationSetup
    settings: CanSettings
    record: bool = False
    faults: tuple[str, ...] = ()
    bus_encoders: dict[str, int] = field(default_factory=dict)
    host_bus: bool = False


def encoder_cob_ids(setup: SimulationSetup, settings: CanSettings) -> dict[str, int]:
    """CAN ids of the emulated encoders of ``setup``'s passive joints.

    Raises:
        ConfigError: an encoder's node id is taken by a drive or the host.
    """
    taken = {*settings.node_ids.values(), settings.host_node_id}
    out: dict[str, int] = {}
    for joint, passive in zip(JOINTS, setup.exoskeleton.passive_mask, strict=True):
        if passive:
            node_id = ENCODER_NODE_IDS[joint]
            if node_id in taken:
                raise ConfigError(
                    f"can.node_ids: node {node_id} is the emulated {joint} encoder's; "
                    "give the drives other node ids"
                )
            out[joint] = 0x180 + node_id
    return out


def parse_fault(spec: str) -> tuple[str, str | None, float]:
    """``kind[:value][@seconds]`` -> (kind, value, delay).

    Kinds: ``drop-tpdos[:N]`` (N SYNCs, default all), ``delay-tpdos:S``, ``no-heartbeat``,
    ``fault[:CODE]``, ``persistent-fault[:CODE]``, ``emcy[:CODE]``, ``bus-off``.

    Raises:
        ConfigError: an unknown kind or a bad value.
    """
    head, _, at = spec.partition("@")
    kind, _, value = head.partition(":")
    if kind not in FAULT_KINDS:
        raise ConfigError(f"--fault {spec!r}: allowed kinds are {', '.join(FAULT_KINDS)}")
    try:
        delay = float(at) if at else 0.0
        if value:
            float(value) if kind == "delay-tpdos" else int(value, 0)
    except ValueError as err:
        raise ConfigError(f"--fault {spec!r}: {err}") from err
    if not (0.0 <= delay <= 3600.0):
        raise ConfigError(f"--fault {spec!r}: the delay must be 0-3600 s")
    return kind, value or None, delay


FAULT_KINDS = (
    "drop-tpdos",
    "delay-tpdos",
    "no-heartbeat",
    "fault",
    "persistent-fault",
    "emcy",
    "bus-off",
)


def _inject(emulator: Any, kind: str, value: str | None) -> None:
    LOG.warning("emulated drive: injecting %s%s", kind, f" ({value})" if value else "")
    if kind == "drop-tpdos":
        emulator.drop_tpdos(int(value, 0) if value else None)
    elif kind == "delay-tpdos":
        emulator.delay_tpdos(float(value or "0.01"))
    elif kind == "no-heartbeat":
        emulator.stop_heartbeat()
    elif kind in ("fault", "persistent-fault"):
        code = int(value, 0) if value else 0x3210
        emulator.raise_fault(code, persistent=kind == "persistent-fault")
    elif kind == "emcy":
        emulator.send_emcy(int(value, 0) if value else 0x4210)
    elif kind == "bus-off":
        emulator.bus_off()


def serve(
    spec: EmulatorSpec,
    wait: Callable[[], None],
    on_ready: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the emulated drives until ``wait()`` returns; what they simulated.

    Returns:
        ``{"syncs", "log"}`` (``log``: the :class:`WorldLog`, or None unless recorded).
    """
    from controller.hardware.emulator import DriveEmulator  # the physics: only here

    faults = [parse_fault(f) for f in spec.faults]
    bus = None
    if spec.host_bus and spec.settings.interface == UNIX_INTERFACE:
        bus = UnixCanBus(channel=spec.settings.channel, hub=True)
    emulator = DriveEmulator(
        spec.setup,
        spec.settings,
        bus,
        record=spec.record,
        bus_encoders=spec.bus_encoders,
        precompute=True,
    )
    timers: list[threading.Timer] = []
    with contextlib.ExitStack() as stack:
        if bus is not None:
            stack.callback(bus.shutdown)
        stack.enter_context(emulator)
        # A drive answers within its cycle: a full collection of this process's start-up
        # heap (canopen, numpy, the physics) took about 100 ms, long enough for the loop's
        # SYNCs to fill the socket; frozen, the collector only looks at what came after.
        gc.collect()
        gc.freeze()
        for kind, value, delay in faults:
            if delay <= 0.0:
                _inject(emulator, kind, value)
            else:
                timer = threading.Timer(delay, _inject, args=(emulator, kind, value))
                timer.daemon = True
                timer.start()
                timers.append(timer)
        if on_ready is not None:
            on_ready(
                {
                    "pid": os.getpid(),
                    "interface": spec.settings.interface,
                    "channel": spec.settings.channel,
                    "node_ids": [d.node_id for d in emulator.drives],
                }
            )
        try:
            wait()
        finally:
            for timer in timers:
                timer.cancel()
    return {
        "syncs": emulator.syncs,
        "log": emulator.log,
        "changed_after_rpdo": emulator.changed_after_rpdo,
    }


def schedule_like_a_drive(priority: int = EMULATOR_RT_PRIORITY) -> str:
    """A drive answers within its cycle whatever else the host runs: SCHED_FIFO at
    ``priority`` (below the loop's 50, so it never preempts the loop) where allowed, else the
    normal scheduler at nice -10 where allowed. Never what the spawning process happened to
    run under (a standby loop warms up under SCHED_IDLE). Returns the policy it got."""
    threads = _threads()
    try:
        for tid in threads:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        return "fifo"
    except (OSError, AttributeError):
        pass
    with contextlib.suppress(OSError, AttributeError):
        for tid in threads:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    return "nice" if raise_priority() else "normal"


def _threads() -> list[int]:
    """This process's threads (Linux: a policy is per thread, and those started before it was
    set keep theirs); elsewhere the calling thread."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _die_with_parent(parent_pid: int) -> None:
    """Linux: SIGTERM when the parent's thread that spawned us ends; then check it is not
    already gone (the race between fork and prctl)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(0)


def _up(conn: Connection, info: dict[str, Any]) -> None:
    """The drives are on the bus: from now on they answer like a drive (every thread of the
    process). The start-up before (imports, the physics' tables: up to seconds of CPU) ran at
    the normal priority: under SCHED_FIFO it held a CPU that another device's drives, at the
    same priority, needed for their cycle, and on two cores they lost their heartbeats."""
    schedule_like_a_drive()
    conn.send(("ready", info))


def child_main(argv: Sequence[str]) -> None:
    """``python -m controller.hardware.emulator_process FD PARENT_PID``."""
    fd, parent_pid = int(argv[0]), int(argv[1])
    _die_with_parent(parent_pid)
    with contextlib.suppress(OSError, AttributeError):  # not the spawning loop's SCHED_FIFO
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    leave_loop_cpu()  # a drive is another computer: never on the loop's CPU
    logging.basicConfig(level=logging.WARNING, format="emulator: %(levelname)s %(message)s")
    conn = Connection(fd)
    spec: EmulatorSpec = conn.recv()

    def wait() -> None:
        with contextlib.suppress(EOFError, OSError):
            conn.recv()  # "close", or end-of-file when the parent is gone

    try:
        report = serve(spec, wait, on_ready=lambda info: _up(conn, info))
    except Exception as err:
        with contextlib.suppress(OSError):
            conn.send(("failed", f"{type(err).__name__}: {err}"))
        raise SystemExit(1) from err
    with contextlib.suppress(OSError):
        conn.send(("closed", report))


class EmulatorProcess:
    """The emulated drives of ``spec`` in a child process; :meth:`close` collects its report.

    The child starts at once (its imports overlap with the caller's own set-up);
    :meth:`wait_ready` blocks until its drives are on the bus.
    """

    def __init__(self, spec: EmulatorSpec) -> None:
        self.spec = spec
        self.syncs = 0
        self.changed_after_rpdo = 0
        self.log: WorldLog | None = None
        ours, theirs = mp.Pipe(duplex=True)
        self._conn = ours
        self._process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "controller.hardware.emulator_process",
                str(theirs.fileno()),
                str(os.getpid()),
            ],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
        )
        theirs.close()
        self._ready = False
        self._closed = False
        self._finalizer = weakref.finalize(self, _kill, self._process)
        ours.send(spec)

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def alive(self) -> bool:
        return self._process.poll() is None

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> dict[str, Any]:
        """Block until the drives are on the bus; what the child reported.

        Raises:
            PlantConnectionError: the child failed, died or did not come up in time.
        """
        try:
            if not self._conn.poll(timeout_s):
                raise PlantConnectionError(
                    f"drive emulator (pid {self.pid}) not ready within {timeout_s:g} s"
                )
            status, info = self._conn.recv()
        except (EOFError, OSError) as err:
            raise PlantConnectionError(
                f"drive emulator (pid {self.pid}) died while starting (exit {self._process.poll()})"
            ) from err
        if status != "ready":
            raise PlantConnectionError(f"drive emulator failed: {info}")
        self._ready = True
        return dict(info)

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Stop the child and keep its report (:attr:`syncs`, :attr:`log`). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._ready and self.alive:
                self._conn.send("close")
                if self._conn.poll(timeout_s):
                    status, report = self._conn.recv()
                    if status == "closed":
                        self.syncs = int(report["syncs"])
                        self.changed_after_rpdo = int(report["changed_after_rpdo"])
                        self.log = report["log"]
        except (EOFError, OSError, BrokenPipeError) as err:
            LOG.warning("drive emulator (pid %d): no report at close: %s", self.pid, err)
        finally:
            self._conn.close()
            try:
                self._process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                LOG.error("drive emulator (pid %d) did not exit: killing it", self.pid)
            self._finalizer()


def _kill(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.kill()
    process.wait()


class EmulatedCanPlant(CanPlant):
    """A :class:`CanPlant` whose drives are emulated in a child process, on a private bus.

    The plant behind ``plant = "can-emulator"``, ``exotutor simulate --plant can-emulator``
    and ``exotutor bench loop``: the whole CAN path (SDO bring-up, PDOs, SYNC, heartbeats)
    runs as on an installation, the drives' physics in their own process. The bus is a
    fresh ``exotutor-unix`` channel, or the given ``socketcan`` channel (a ``vcan``).

    Args:
        setup: the simulated patient and exoskeleton (the emulator's world).
        record: keep the world's hidden truth; :attr:`log` is filled when the plant stops.
        settings: as :class:`CanPlant`; ``interface`` and ``channel`` are replaced unless
            ``interface`` is ``socketcan``.
        faults: injections in the emulator (``exotutor emulate-drive --fault``).
        setting_fields: single settings fields to override.
    """

    kind = "can-emulator"

    def __init__(
        self,
        setup: SimulationSetup | None = None,
        *,
        record: bool = False,
        settings: CanSettings | None = None,
        faults: Sequence[str] = (),
        **setting_fields: Any,
    ) -> None:
        setup = setup if setup is not None else SimulationSetup()
        base = settings if settings is not None else CanSettings()
        fields = {**setting_fields}
        if fields.get("interface", base.interface) != "socketcan":
            fields["interface"] = UNIX_INTERFACE
            fields["channel"] = f"emulator-{uuid.uuid4().hex[:12]}"
        resolved = base.replace(**fields)
        cob_ids = encoder_cob_ids(setup, resolved)
        encoders = {j: BusEncoder(cob, ENCODER_COUNTS_PER_REV) for j, cob in cob_ids.items()}
        for fault in faults:
            parse_fault(fault)
        super().__init__(setup, settings=resolved, encoders=encoders)
        self._log = WorldLog(0) if record else None
        self.emulator = EmulatorProcess(
            EmulatorSpec(
                setup,
                resolved,
                record,
                tuple(faults),
                cob_ids,
                host_bus=resolved.interface == UNIX_INTERFACE,
            )
        )

    @property
    def log(self) -> WorldLog | None:
        """The world's hidden truth (filled in when the plant stops)."""
        return self._log

    def _start(self) -> PlantMeasurement:
        self.emulator.wait_ready()
        return super()._start()

    def stop(self) -> None:
        super().stop()
        self.emulator.close()  # also when the plant never started
        if self._log is not None and self.emulator.log is not None:
            self._log.__dict__.update(self.emulator.log.__dict__)


if __name__ == "__main__":
    from controller.hardware.emulator_process import child_main as _main

    _main(sys.argv[1:])
