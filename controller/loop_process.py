"""The real-time loop in its own process, with a command channel and a state channel.

A web server's Python work must not share the loop's GIL (NOTES: one busy thread makes a
200 Hz loop miss nearly every deadline), so :class:`LoopProcess` runs
:class:`~controller.loop.RealTimeLoop` in a ``spawn``-ed process:

* **command channel** — a ``multiprocessing`` pipe. The parent sends a
  :class:`~controller.loop.Command` (start, pause, resume, stop, e-stop, reset, set weights,
  set controller parameters, status) and waits for the :class:`~controller.loop.CommandReply`;
  the loop process reads the pipe in each tick's slack and validates everything itself, so
  a command acts at the next tick (an e-stop within one tick). If the parent dies the pipe
  closes, and the loop process stops the plant and exits.
* **state channel** — :class:`StateChannel`, shared memory written only by the loop process
  and never locked: the latest status, a ring of packed telemetry frames
  (:meth:`~controller.telemetry.TelemetryFrame.pack`) and a ring of safety events. Any
  number of readers (:class:`TelemetryReader`, one per consumer: the recorder, each
  dashboard client) keep their own cursor; a slow reader loses the oldest frames (it is
  told how many) and never slows the loop, which does not know it exists.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.controllers import make_controller
from controller.conventions import JOINTS
from controller.errors import ConfigError, ExotutorError
from controller.loop import (
    RUN_STATES,
    Command,
    CommandReply,
    GetStatus,
    LoopStatus,
    MonotonicClock,
    RealTimeLoop,
    RunState,
    Start,
    Stop,
    make_estimator_stage,
)
from controller.plant import make_plant
from controller.safety import EVENT_KINDS, SAFETY_STATES, SafetyEvent, SafetyLimits
from controller.simulator import SimulatedLeg, SimulationSetup, Simulator
from controller.telemetry import PACKED_COLUMNS, TelemetryFrame
from controller.types import StepRecord

LOG = logging.getLogger(__name__)

N_COLUMNS = len(PACKED_COLUMNS)
STATUS_FIELDS: tuple[str, ...] = (
    "run_state",
    "safety_state",
    "tick",
    "step",
    "misses",
    "skipped",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
    "updated_unix_s",
    "assistance_scale",
)
EVENT_FIELDS: tuple[str, ...] = ("t_s", "tick", "kind", "joint", "value", "limit")
PERCENTILE_EVERY_TICKS = 200


class LoopProcessError(ExotutorError):
    """The loop process did not start, did not answer, or died."""


class StateChannel:
    """Shared memory from the loop process (the one writer) to any number of readers.

    Create it in the parent and hand it to the process at spawn time.

    Args:
        frame_capacity: telemetry frames kept (at 200 Hz, 4096 is 20 s).
        event_capacity: safety events kept.
    """

    def __init__(
        self,
        ctx: Any | None = None,
        frame_capacity: int = 4096,
        event_capacity: int = 1024,
    ) -> None:
        ctx = ctx if ctx is not None else mp.get_context("spawn")
        if not (16 <= frame_capacity <= 1 << 22):
            raise ConfigError(
                f"loop.frame_capacity = {frame_capacity}: allowed range is 16-4194304"
            )
        self.frame_capacity = frame_capacity
        self.event_capacity = event_capacity
        self._frames_raw = ctx.RawArray("f", frame_capacity * N_COLUMNS)
        self._frame_count_raw = ctx.RawArray("q", 1)
        self._status_raw = ctx.RawArray("d", len(STATUS_FIELDS))
        self._events_raw = ctx.RawArray("d", event_capacity * len(EVENT_FIELDS))
        self._event_count_raw = ctx.RawArray("q", 1)
        self._views()

    def _views(self) -> None:
        self.frames = np.frombuffer(self._frames_raw, dtype=np.float32).reshape(
            self.frame_capacity, N_COLUMNS
        )
        self.frame_count = np.frombuffer(self._frame_count_raw, dtype=np.int64)
        self.status_block = np.frombuffer(self._status_raw, dtype=np.float64)
        self.events = np.frombuffer(self._events_raw, dtype=np.float64).reshape(
            self.event_capacity, len(EVENT_FIELDS)
        )
        self.event_count = np.frombuffer(self._event_count_raw, dtype=np.int64)

    def __getstate__(self) -> dict[str, Any]:
        return {
            k: v
            for k, v in self.__dict__.items()
            if k.endswith("_raw") or k in ("frame_capacity", "event_capacity")
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    # -- writer (the loop process) --------------------------------------------------------

    def write_frame(self, frame: TelemetryFrame) -> None:
        n = int(self.frame_count[0])
        self.frames[n % self.frame_capacity] = frame.pack()
        self.frame_count[0] = n + 1  # published after the row is complete

    def write_event(self, event: SafetyEvent) -> None:
        n = int(self.event_count[0])
        joint = JOINTS.index(event.joint) if event.joint else -1
        self.events[n % self.event_capacity] = (
            event.t_s,
            event.tick,
            EVENT_KINDS.index(event.kind),
            joint,
            event.value,
            event.limit,
        )
        self.event_count[0] = n + 1

    def write_status(self, status: LoopStatus, keep_percentiles: bool = False) -> None:
        """Publish ``status``; ``keep_percentiles`` leaves the last p50/p99 in place."""
        b = self.status_block
        b[0] = RUN_STATES.index(RunState(status.run_state))
        b[1] = SAFETY_STATES.index(status.safety_state)
        b[2:6] = (status.tick, status.step, status.misses, status.skipped)
        if not keep_percentiles:
            b[6:8] = (status.lateness_p50_us, status.lateness_p99_us)
        b[8] = status.lateness_max_us
        b[9] = time.time()
        b[10] = status.assistance_scale

    # -- readers -----------------------------------------------------------------------------

    def status(self, controller: str = "", params: Mapping[str, Any] | None = None) -> LoopStatus:
        """The latest status the loop wrote (the percentiles are refreshed every 200 ticks)."""
        b = self.status_block.copy()
        return LoopStatus(
            run_state=RUN_STATES[int(b[0])].value,
            safety_state=SAFETY_STATES[int(b[1])],
            tick=int(b[2]),
            step=int(b[3]),
            misses=int(b[4]),
            skipped=int(b[5]),
            lateness_p50_us=float(b[6]),
            lateness_p99_us=float(b[7]),
            lateness_max_us=float(b[8]),
            controller=controller,
            controller_params=dict(params or {}),
            assistance_scale=float(b[10]),
        )

    def latest_frame(self) -> TelemetryFrame | None:
        """The newest frame, or None before the first tick."""
        for _ in range(3):
            n = int(self.frame_count[0])
            if n == 0:
                return None
            row = self.frames[(n - 1) % self.frame_capacity].copy()
            if int(self.frame_count[0]) - n < self.frame_capacity - 1:
                return TelemetryFrame.unpack(row)
        return None


class TelemetryReader:
    """One consumer's cursor on the state channel (recorder, a dashboard client ...).

    ``read()`` returns the frames written since the last call as packed rows, oldest first;
    :attr:`dropped` counts the frames this reader lost by falling more than a ring behind.
    """

    def __init__(self, channel: StateChannel, from_start: bool = False) -> None:
        self.channel = channel
        self.cursor = 0 if from_start else int(channel.frame_count[0])
        self.event_cursor = 0 if from_start else int(channel.event_count[0])
        self.dropped = 0

    def read(self) -> NDArray[np.float32]:
        """New rows, shape (n, len(PACKED_COLUMNS)) (columns: ``PACKED_COLUMNS``)."""
        ch = self.channel
        cap = ch.frame_capacity
        end = int(ch.frame_count[0])
        first = max(self.cursor, end - cap + 1)
        self.dropped += first - self.cursor
        idx = np.arange(first, end)
        rows = ch.frames[idx % cap].copy()
        after = int(ch.frame_count[0])
        valid = idx > after - cap  # rows the writer may have overwritten meanwhile are dropped
        self.dropped += int(np.count_nonzero(~valid))
        self.cursor = end
        return rows[valid]

    def frames(self) -> list[TelemetryFrame]:
        return [TelemetryFrame.unpack(row) for row in self.read()]

    def events(self) -> list[SafetyEvent]:
        """Safety events since the last call (oldest first)."""
        ch = self.channel
        end = int(ch.event_count[0])
        first = max(self.event_cursor, end - ch.event_capacity)
        out = []
        for i in range(first, end):
            t_s, tick, kind, joint, value, limit = ch.events[i % ch.event_capacity]
            name = JOINTS[int(joint)] if joint >= 0 else ""
            kind_name = EVENT_KINDS[int(kind)]
            where = f" at the {name}" if name else ""
            limit_text = "" if math.isnan(limit) else f" (limit {limit:g})"
            out.append(
                SafetyEvent(
                    float(t_s),
                    int(tick),
                    kind_name,
                    name,
                    float(value),
                    float(limit),
                    f"{kind_name}{where}"
                    + ("" if math.isnan(value) else f": {value:g}{limit_text}"),
                )
            )
        self.event_cursor = end
        return out


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """Everything the loop process builds its session from (picklable).

    Attributes:
        setup: the system (and, for ``sim``/``can-emulator``, the simulated patient); its
            ``control_rate_hz`` is the loop's rate.
        plant: ``sim``, ``can`` or ``can-emulator``.
        plant_options: keyword options of the plant (CAN settings fields ...).
        controller: controller kind; ``controller_params`` its parameters.
        estimator: patient-torque estimator kind, or None.
        safety: the supervisor's limits (None: defaults with the setup's torque limit).
        max_ticks: end the session (FINISHED) after this many ticks; None: until stopped.
        autostart: start ticking without waiting for a Start command.
        spin_s: sleep-then-spin margin of the clock, s (0: sleep only).
        switch_interval_s: ``sys.setswitchinterval`` in the loop process (the CAN receive
            threads hand the GIL back sooner).
        realtime_priority: run the loop process under ``SCHED_FIFO`` at this priority
            (1-99; Linux, needs CAP_SYS_NICE); None: the normal scheduler. On a loaded
            machine it keeps other processes from delaying a tick's wake-up.
        frame_capacity, event_capacity: ring sizes of the state channel.
    """

    setup: SimulationSetup = field(default_factory=SimulationSetup)
    plant: str = "sim"
    plant_options: Mapping[str, Any] = field(default_factory=dict)
    controller: str = "fixed"
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    estimator: str | None = None
    safety: SafetyLimits | None = None
    max_ticks: int | None = None
    autostart: bool = False
    spin_s: float = 0.0003
    switch_interval_s: float = 0.0005
    realtime_priority: int | None = None
    frame_capacity: int = 4096
    event_capacity: int = 1024

    def __post_init__(self) -> None:
        if self.max_ticks is not None and not (1 <= self.max_ticks <= 10**9):
            raise ConfigError(f"loop.max_ticks = {self.max_ticks}: allowed range is 1-1e9")
        if not (1e-5 <= self.switch_interval_s <= 0.1):
            raise ConfigError(
                f"loop.switch_interval_s = {self.switch_interval_s}: allowed range is 1e-5-0.1"
            )
        if self.realtime_priority is not None and not (1 <= self.realtime_priority <= 99):
            raise ConfigError(
                f"loop.realtime_priority = {self.realtime_priority}: allowed range is 1-99"
            )

    def build(
        self,
        channel: StateChannel | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> RealTimeLoop:
        """The loop this configuration describes (in the calling process).

        Raises:
            ConfigError: a bad plant, controller or estimator name or parameter.
        """
        controller = make_controller(self.controller, dict(self.controller_params))
        plant = make_plant(self.plant, self.setup, **dict(self.plant_options))
        loop = RealTimeLoop(
            plant,
            controller,
            self.setup,
            safety=self.safety,
            clock=MonotonicClock(self.spin_s),
            publish=channel.write_frame if channel is not None else None,
            on_event=channel.write_event if channel is not None else None,
            on_step=on_step,
            controller_params=self.controller_params,
        )
        if self.estimator is not None:
            loop.estimator = make_estimator_stage(self.estimator, loop.context.model)
        return loop


def set_realtime_priority(priority: int) -> bool:
    """Put this process's thread (and the threads it starts later) under SCHED_FIFO.

    Returns False (and logs why) where the system does not allow it.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as err:
        LOG.warning("SCHED_FIFO priority %d not available: %s", priority, err)
        return False
    return True


class _Server:
    """The loop process's side of the channels: answers commands in each tick's slack."""

    def __init__(
        self, loop: RealTimeLoop, conn: Connection, channel: StateChannel, max_ticks: int | None
    ) -> None:
        self.loop = loop
        self.conn = conn
        self.channel = channel
        self.max_ticks = max_ticks
        self.done = False

    def poll(self) -> None:
        loop = self.loop
        try:
            while self.conn.poll():
                command = self.conn.recv()
                if not isinstance(command, Command):
                    self.conn.send(CommandReply(False, f"not a command: {command!r}"))
                    continue
                self.conn.send(loop.handle(command))
                self.done |= isinstance(command, Stop)
        except (EOFError, OSError):  # the parent is gone: stop the plant and leave
            loop.stop()
            self.done = True
        ticking = loop.run_state in (RunState.RUNNING, RunState.PAUSED)
        if ticking and self.max_ticks is not None and loop.tick_index >= self.max_ticks:
            loop.stop(finished=True)
        fresh = loop.tick_index % PERCENTILE_EVERY_TICKS == 0 or loop.run_state not in (
            RunState.RUNNING,
            RunState.PAUSED,
        )
        self.channel.write_status(loop.status(percentiles=fresh), keep_percentiles=not fresh)


def warm_up(config: LoopConfig) -> float:
    """Compile (numba) and touch everything the loop will run, before the plant is up.

    A fresh install has no compiled kernels yet: the first call of the leg's dynamics, the
    MPC's rollout or an estimator compiles for seconds, which inside a tick would miss
    hundreds of deadlines and, on a CAN plant, starve the heartbeat threads until the drive
    trips. One simulated step of a throw-away controller of the same kind (and one estimator
    update) takes that cost here; with numba's cache warm it is tens of milliseconds.

    Returns:
        The time it took, s.
    """
    started = time.perf_counter()
    twin = make_controller(config.controller, dict(config.controller_params))
    Simulator(config.setup, twin).run(1)
    if config.estimator is not None:
        model = SimulatedLeg(config.setup).model
        estimator = make_estimator_stage(config.estimator, model)
        q = np.asarray(config.setup.gait.sample(config.setup.gait.toe_off_phase).q_rad)
        estimator.reset(q, np.zeros(3))
        estimator.update(q, np.zeros(3), np.zeros(3), config.setup.dt_s)
    return time.perf_counter() - started


def _offer(steps: Any) -> Callable[[StepRecord], None]:
    """Hand step records to the parent without ever waiting (a full queue drops the record)."""

    def put(record: StepRecord) -> None:
        with contextlib.suppress(queue.Full):
            steps.put_nowait(record)

    return put


def _serve(config: LoopConfig, conn: Connection, channel: StateChannel, steps: Any) -> None:
    """The loop process: build, report ready, then tick and answer commands until Stop."""
    sys.setswitchinterval(config.switch_interval_s)
    if config.realtime_priority is not None:
        set_realtime_priority(config.realtime_priority)
    try:
        LOG.info("loop warm-up took %.2f s", warm_up(config))
        loop = config.build(channel, _offer(steps) if steps is not None else None)
    except Exception as err:  # report any set-up failure to the parent, then exit
        conn.send(CommandReply(False, f"loop set-up failed: {err}"))
        return
    server = _Server(loop, conn, channel, config.max_ticks)
    channel.write_status(loop.status())
    conn.send(CommandReply(True, "ready", loop.status()))
    if config.autostart:
        conn.send(loop.handle(Start()))
    try:
        while not server.done:
            if loop.run_state in (RunState.RUNNING, RunState.PAUSED):
                loop.run(poll=server.poll)
            else:
                conn.poll(0.05)
                server.poll()
    finally:
        loop.stop(finished=loop.run_state is RunState.FINISHED)
        channel.write_status(loop.status())
        if steps is not None:  # exit even if the parent stopped reading step records
            steps.cancel_join_thread()


class LoopProcess:
    """A :class:`~controller.loop.RealTimeLoop` in a ``spawn``-ed process.

    Use as a context manager, or call :meth:`close`::

        with LoopProcess(LoopConfig(plant="can-emulator")) as proc:
            proc.command(Start())
            reader = proc.reader()
            ...
            proc.command(EStop())

    Args:
        config: what the process builds.
        start_timeout_s: how long to wait for the process to report ready.
        step_records: also pass each finished step's record back (:meth:`step_records`).

    Raises:
        LoopProcessError: (from :meth:`start`) the process failed to build its session.
    """

    def __init__(
        self, config: LoopConfig, start_timeout_s: float = 60.0, step_records: bool = False
    ) -> None:
        self.config = config
        self.start_timeout_s = start_timeout_s
        self._ctx = mp.get_context("spawn")
        self.channel = StateChannel(self._ctx, config.frame_capacity, config.event_capacity)
        self._steps: Any = self._ctx.Queue(maxsize=64) if step_records else None
        self._conn: Connection | None = None
        self._process: Any = None
        self._lock = threading.Lock()
        self.last_reply: CommandReply | None = None

    def start(self) -> CommandReply:
        """Spawn the process and wait until its session is built (plant not started)."""
        parent, child = self._ctx.Pipe(duplex=True)
        self._process = self._ctx.Process(
            target=_serve,
            args=(self.config, child, self.channel, self._steps),
            name="exotutor-loop",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._conn = parent
        try:
            if not parent.poll(self.start_timeout_s):
                raise LoopProcessError(f"loop process not ready within {self.start_timeout_s} s")
            reply: CommandReply = parent.recv()
            if not reply.ok:
                raise LoopProcessError(reply.message)
            if self.config.autostart:
                reply = parent.recv()
        except (EOFError, OSError) as err:
            self.close()
            raise LoopProcessError(f"the loop process died while starting: {err!r}") from err
        except LoopProcessError:
            self.close()
            raise
        self.last_reply = reply
        return reply

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def command(self, command: Command, timeout_s: float = 10.0) -> CommandReply:
        """Send one command and wait for the loop's reply.

        Raises:
            LoopProcessError: the process is not running or did not answer in time.
        """
        with self._lock:
            if self._conn is None or not self.alive:
                raise LoopProcessError("the loop process is not running")
            try:
                self._conn.send(command)
                if not self._conn.poll(timeout_s):
                    raise LoopProcessError(f"no reply to {command.name} within {timeout_s} s")
                reply: CommandReply = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError) as err:
                raise LoopProcessError(f"the loop process died: {err}") from err
        self.last_reply = reply
        return reply

    def status(self) -> LoopStatus:
        """The latest status from shared memory (no round trip)."""
        params = (
            self.last_reply.status.controller_params
            if self.last_reply and self.last_reply.status
            else {}
        )
        kind = (
            self.last_reply.status.controller if self.last_reply and self.last_reply.status else ""
        )
        return self.channel.status(kind, params)

    def reader(self, from_start: bool = False) -> TelemetryReader:
        """A new telemetry/event cursor for one consumer."""
        return TelemetryReader(self.channel, from_start)

    def step_records(self) -> list[StepRecord]:
        """The step records the loop finished since the last call (empty unless asked for)."""
        out: list[StepRecord] = []
        if self._steps is None:
            return out
        while True:
            try:
                out.append(self._steps.get_nowait())
            except (queue.Empty, OSError, EOFError):
                return out

    def wait_for(self, run_state: str, timeout_s: float) -> bool:
        """Poll the shared status until ``run_state`` (e.g. ``finished``) or the timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.channel.status().run_state == run_state:
                return True
            if not self.alive:
                return self.channel.status().run_state == run_state
            time.sleep(0.02)
        return False

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the session (zero torque) and end the process; idempotent."""
        if self._process is None:
            return
        if self.alive and self._conn is not None:
            with contextlib.suppress(LoopProcessError):
                self.command(Stop(), timeout_s)
        self._process.join(timeout_s)
        if self._process.is_alive():
            LOG.error("loop process %s did not exit: terminating", self._process.pid)
            self._process.terminate()
            self._process.join(2.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._process = None

    def __enter__(self) -> LoopProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _stream(channel: StateChannel, stop: Any, counter: Any, period_s: float) -> None:
    """A dashboard's telemetry stream: every frame as JSON and MessagePack, as it comes."""
    import json

    import msgpack

    reader = TelemetryReader(channel)
    names = PACKED_COLUMNS
    while not stop.is_set():
        rows = reader.read()
        for row in rows:
            frame = dict(zip(names, row.tolist(), strict=True))
            json.dumps(frame)
            msgpack.packb(frame)
        with counter.get_lock():
            counter.value += len(rows)
        time.sleep(period_s)


class TelemetryStreamer:
    """A second process that consumes the loop's telemetry the way the web server would.

    It reads every frame from the state channel and encodes it as JSON and MessagePack, so
    a benchmark can show that a busy consumer in another process does not disturb the loop.

    Args:
        channel: the loop's state channel.
        period_s: how often it wakes up to read (the server's batching period), s.
    """

    def __init__(self, channel: StateChannel, period_s: float = 0.005) -> None:
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._count = ctx.Value("q", 0)
        self._process = ctx.Process(
            target=_stream,
            args=(channel, self._stop, self._count, period_s),
            name="exotutor-telemetry-stream",
            daemon=True,
        )

    @property
    def frames(self) -> int:
        """Frames encoded so far."""
        return int(self._count.value)

    def start(self) -> TelemetryStreamer:
        self._process.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(2.0)

    def __enter__(self) -> TelemetryStreamer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def benchmark_loop(
    rate_hz: float,
    duration_s: float,
    plant: str = "can-emulator",
    *,
    stream: bool = False,
    spin_s: float = 0.0003,
    progress: Any | None = None,
    plant_options: Mapping[str, Any] | None = None,
    realtime_priority: int | None = None,
) -> dict[str, Any]:
    """Run a fixed-impedance session in a loop process and report how well it kept time.

    Args:
        rate_hz: loop rate (50-2000 Hz).
        duration_s: length of the run, s.
        plant: ``sim`` or ``can-emulator``.
        stream: run a :class:`TelemetryStreamer` beside it.
        spin_s: sleep-then-spin margin (0: sleep only, the baseline).
        progress: ``progress(done_ticks, total_ticks)`` while it runs.
        realtime_priority: SCHED_FIFO priority of the loop process (None: normal).
        plant_options: options of the plant; for ``can-emulator`` the TxPDO timeout defaults
            to 90 % of the period here (the emulator computes the leg's physics in the same
            process, about 0.3 ms per SYNC, which a real drive does not).

    Returns:
        ``{"rate_hz", "lateness_p50_us", "lateness_p99_us", "misses", "ticks", "skipped",
        "lateness_max_us", "plant", "duration_s", "stream", "frames_streamed",
        "safety_state", "realtime_priority"}``.

    Raises:
        ConfigError: a rate, duration or plant out of range.
        LoopProcessError: the loop process failed.
    """
    if not (0.1 <= duration_s <= 3600.0):
        raise ConfigError(f"duration = {duration_s}: allowed range is 0.1-3600 s")
    if plant not in ("sim", "can-emulator"):
        raise ConfigError(f"plant = {plant!r}: allowed values are sim, can-emulator")
    setup = SimulationSetup(control_rate_hz=rate_hz)
    ticks = max(1, round(rate_hz * duration_s))
    config = LoopConfig(setup=setup, plant=plant, max_ticks=ticks, spin_s=spin_s, autostart=False)
    streamed = 0
    with LoopProcess(config) as proc:
        streamer = TelemetryStreamer(proc.channel).start() if stream else None
        try:
            reply = proc.command(Start())
            if not reply.ok:
                raise LoopProcessError(reply.message)
            deadline = time.monotonic() + 2.0 * duration_s + 30.0
            while time.monotonic() < deadline:
                status = proc.channel.status()
                if progress is not None:
                    progress(min(status.tick, ticks), ticks)
                if status.run_state in ("finished", "stopped") or not proc.alive:
                    break
                time.sleep(0.05)
            final = proc.command(GetStatus()).status
        finally:
            if streamer is not None:
                streamed = streamer.frames
                streamer.close()
    assert final is not None
    return {
        "rate_hz": rate_hz,
        "lateness_p50_us": final.lateness_p50_us,
        "lateness_p99_us": final.lateness_p99_us,
        "misses": final.misses,
        "ticks": final.tick,
        "skipped": final.skipped,
        "lateness_max_us": final.lateness_max_us,
        "plant": plant,
        "duration_s": duration_s,
        "stream": stream,
        "frames_streamed": streamed,
        "safety_state": final.safety_state,
        "realtime_priority": realtime_priority,
    }


__all__ = [
    "LoopConfig",
    "LoopProcess",
    "LoopProcessError",
    "StateChannel",
    "TelemetryReader",
    "TelemetryStreamer",
    "benchmark_loop",
]
