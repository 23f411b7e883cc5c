"""The real-time loop in its own process, with a command channel and a state channel.

A web server's Python work must not share the loop's GIL (docs/architecture.md: one busy thread makes a
200 Hz loop miss nearly every deadline), so :class:`LoopProcess` runs
:class:`~controller.runtime.loop.RealTimeLoop` in a ``spawn``-ed process:

* **command channel** — a ``multiprocessing`` pipe. The parent sends a
  :class:`~controller.runtime.commands.Command` (start, pause, resume, stop, e-stop, reset, set weights,
  set controller parameters, status) and waits for the :class:`~controller.runtime.commands.CommandReply`;
  the loop process reads the pipe in each tick's slack and validates everything itself, so
  a command acts at the next tick (an e-stop within one tick). If the parent dies the pipe
  closes, and the loop process stops the plant and exits.
* **state channel** — :class:`StateChannel`, shared memory written only by the loop process
  and never locked: the latest status, a ring of packed telemetry frames
  (:meth:`~controller.runtime.telemetry.TelemetryFrame.pack`) and a ring of safety events. Any
  number of readers (:class:`TelemetryReader`, one per consumer: the recorder, each
  dashboard client) keep their own cursor; a slow reader loses the oldest frames (it is
  told how many) and never slows the loop, which does not know it exists.
"""

from __future__ import annotations

import contextlib
import gc
import logging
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

from controller.control.base import make_controller
from controller.errors import ConfigError, ExotutorError
from controller.runtime.channel import StateChannel, TelemetryReader
from controller.runtime.commands import (
    Command,
    CommandReply,
    LoopStatus,
    RunState,
    Start,
    Stop,
)
from controller.runtime.loop import RealTimeLoop, make_estimator_stage
from controller.runtime.orphan import SPAWN
from controller.runtime.plant import make_plant
from controller.runtime.realtime import PLANNER_RT_PRIORITY, lock_memory, pin_to_cpu
from controller.runtime.safety import SafetyLimits
from controller.runtime.safety_block import SafetyBlock
from controller.runtime.spool import SpoolWriter
from controller.runtime.telemetry import TelemetryFrame
from controller.runtime.timing import ManualClock, MonotonicClock
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

LOG = logging.getLogger(__name__)

PERCENTILE_EVERY_TICKS = 200
PLANT_HEALTH_EVERY_TICKS = 40
"""How often the loop publishes its plant's health (drive state, heartbeat age, bus load):
five times a second at 200 Hz."""


class LoopProcessError(ExotutorError):
    """The loop process did not start, did not answer, or died."""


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
        spool_path: the session's spool file (:mod:`controller.runtime.spool`): every frame
            is also appended there, by this process; None: no spool.
        session_id: the session the spool records (its header says so).
        spool_meta: more metadata for the spool's header (the store it belongs to ...).
        loop_cpu: pin the loop process to this CPU (and a drive emulator it spawns to the
            others; :mod:`controller.runtime.realtime`); None: wherever the kernel puts it
            (several sessions at once must not share one CPU).
        lock_memory: lock the loop process's memory (``mlockall(MCL_CURRENT)``) once it is
            built, where the system allows it, so no tick waits for a page fault of the
            start-up heap. Off by default: on the 2-core test machine it did not lower the
            misses, and ``MCL_FUTURE`` (locking every later allocation, thread stacks
            included) stalled the loop for seconds once.
        warm_live_changes: at warm-up also load every estimator and every controller kind a
            live change may ask for (the first estimator change otherwise loaded its
            compiled kernels inside the loop: 0.35 s, seventy missed deadlines at 200 Hz).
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
    spool_path: str | None = None
    session_id: int = 0
    spool_meta: Mapping[str, Any] = field(default_factory=dict)
    loop_cpu: int | None = None
    lock_memory: bool = False
    warm_live_changes: bool = True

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
        safety_block: SafetyBlock | None = None,
        spool: SpoolWriter | None = None,
    ) -> RealTimeLoop:
        """The loop this configuration describes (in the calling process); ``spool``, if
        given, gets every published frame after the state channel.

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
            publish=_publisher(channel, spool),
            on_event=channel.write_event if channel is not None else None,
            on_step=on_step,
            controller_params=self.controller_params,
            safety_block=safety_block,
            plan_steps_off_tick=True,
        )
        if self.estimator is not None:
            loop.estimator = make_estimator_stage(self.estimator, loop.context.model)
        return loop


def _publisher(
    channel: StateChannel | None, spool: SpoolWriter | None
) -> Callable[[TelemetryFrame], None] | None:
    """What the loop calls with each tick's frame: the state channel, then the spool (the row
    the channel just packed: a frame is packed once a tick)."""
    if spool is None:
        return channel.write_frame if channel is not None else None
    if channel is None:

        def spool_only(frame: TelemetryFrame) -> None:
            spool.append(frame)

        return spool_only
    ring = channel

    def publish(frame: TelemetryFrame) -> None:
        ring.write_frame(frame)
        spool.append_row(ring.frames[(int(ring.frame_count[0]) - 1) % ring.frame_capacity])

    return publish


def _open_spool(config: LoopConfig) -> SpoolWriter | None:
    """The session's spool, created before the plant is up (``SpoolError`` if it cannot be)."""
    if config.spool_path is None:
        return None
    return SpoolWriter(
        config.spool_path,
        config.session_id,
        meta=config.spool_meta,
        ahead_rows=round(120.0 / config.setup.dt_s),  # two minutes of rows
    )


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread (and the threads it starts later) under SCHED_FIFO at
    ``priority``, and the process's other threads, already started (the step planner, the
    spool's sync, the parent watch), at :data:`PLANNER_RT_PRIORITY`: below the loop and the
    drive emulator, above the rest of the machine (:func:`lower_this_thread`).

    Returns False (and logs why) where the system does not allow it.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as err:
        LOG.warning("SCHED_FIFO priority %d not available: %s", priority, err)
        return False
    me = threading.get_native_id()
    with contextlib.suppress(OSError):
        for tid in (int(t) for t in os.listdir("/proc/self/task")):
            if tid != me:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(PLANNER_RT_PRIORITY))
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
        if ticking and loop.tick_index % PLANT_HEALTH_EVERY_TICKS == 0:
            health = loop.plant.health()
            if health is not None:
                self.channel.write_plant(health)


def warm_estimators(config: LoopConfig) -> None:
    """Build every estimator kind and run its compiled step (a live change to another
    estimator then costs a constructor, not a kernel load)."""
    from controller.estimation.registry import ESTIMATORS

    model = config.setup.leg_model()
    q = np.asarray(config.setup.gait.sample(config.setup.gait.toe_off_phase).q_rad)
    for kind in ESTIMATORS:
        estimator = make_estimator_stage(kind, model)
        estimator.reset(q, np.zeros(3))
        for i in range(1, 4):
            estimator.update(q + 1e-3 * i, np.zeros(3), np.zeros(3), config.setup.dt_s)


def warm_up_live_changes(config: LoopConfig) -> float:
    """:func:`warm_up` for every kind in :data:`WARM_KINDS` and every estimator, so that no
    live change loads code inside the session (:attr:`LoopConfig.warm_live_changes`).
    Returns the time it took, s."""
    started = time.perf_counter()
    for kind in WARM_KINDS:
        if kind != config.controller:
            try:
                warm_up(LoopConfig(setup=config.setup, controller=kind))
            except Exception as err:  # only slower at that change
                LOG.warning("warm-up of %s for live changes failed: %s", kind, err)
    warm_estimators(config)
    return time.perf_counter() - started


def warm_up(config: LoopConfig) -> float:
    """Compile (numba) and touch everything the loop will run, before the plant is up.

    A fresh install has no compiled kernels yet: the first call of the leg's dynamics, the
    MPC's rollout or an estimator compiles for seconds, which inside a tick would miss
    hundreds of deadlines and, on a CAN plant, starve the heartbeat threads until the drive
    trips. One step of a throw-away controller of the same kind through an unpaced loop on the
    simulated plant (and one estimator update) takes that cost here; with numba's cache warm it
    is tens of milliseconds.

    Returns:
        The time it took, s.
    """
    started = time.perf_counter()
    twin = make_controller(config.controller, dict(config.controller_params))
    rehearsal = RealTimeLoop(
        make_plant("sim", config.setup), twin, config.setup, clock=ManualClock()
    )
    try:
        rehearsal.run(config.setup.ticks_per_step)
    finally:
        rehearsal.stop(finished=True)
        gc.unfreeze()  # the rehearsal froze the heap at its start; the session's loop will again
    if config.estimator is not None:
        model = config.setup.leg_model()
        estimator = make_estimator_stage(config.estimator, model)
        q = np.asarray(config.setup.gait.sample(config.setup.gait.toe_off_phase).q_rad)
        estimator.reset(q, np.zeros(3))
        for i in range(1, 4):  # two intervals past the reset: the filter's compiled step runs
            estimator.update(q + 1e-3 * i, np.zeros(3), np.zeros(3), config.setup.dt_s)
    return time.perf_counter() - started


WARM_KINDS: tuple[str, ...] = ("mpc", "optimal", "fixed")


def _warm_kinds(kinds: tuple[str, ...], estimator: str) -> None:
    # the lowest CPU priority: a session's loop that starts meanwhile must not wait for us
    with contextlib.suppress(OSError):
        os.nice(19)
    for kind in kinds:
        try:
            warm_up(LoopConfig(controller=kind, estimator=estimator))
        except Exception as err:  # a cache that could not be filled is only slower
            LOG.warning("warm-up of %s failed: %s", kind, err)


def warm_up_in_background(kinds: tuple[str, ...] = WARM_KINDS, estimator: str = "augmented") -> Any:
    """Fill numba's on-disk cache for the loop's kernels in a process of its own, so the
    first session after an install or an upgrade does not compile at its start (the server
    calls this when it starts; it does not wait). Returns the process."""
    ctx = SPAWN  # gone with the server, even mid-start (orphan.py)
    process = ctx.Process(
        target=_warm_kinds, args=(kinds, estimator), name="exotutor-warm-up", daemon=True
    )
    process.start()
    return process


def _scheduler(pid: int, idle: bool) -> None:
    """``SCHED_IDLE`` (only the CPU time nobody else wants) or back to the normal scheduler.

    An unprivileged process may go back from ``SCHED_IDLE`` to ``SCHED_OTHER`` (its nice value
    is unchanged), unlike a raised nice value: the standby can warm up without taking a
    running loop's CPU, and then run its own session at the normal priority."""
    with contextlib.suppress(AttributeError, PermissionError, OSError):
        policy = os.SCHED_IDLE if idle else os.SCHED_OTHER
        os.sched_setscheduler(pid, policy, os.sched_param(0))


def _standby(
    conn: Connection,
    channel: StateChannel,
    steps: Any,
    safety_block: SafetyBlock,
    estimator: str | None,
) -> None:
    """A loop process ahead of its session: imports and compiled kernels loaded at idle
    priority, then it waits for its session's :class:`LoopConfig` and serves it."""
    for kind in WARM_KINDS:
        if conn.poll(0):  # taken up before it finished: its session's warm-up does the rest
            break
        try:
            warm_up(LoopConfig(controller=kind, estimator=estimator))
        except Exception as err:  # only slower: the session's own warm-up compiles it
            LOG.warning("standby warm-up of %s failed: %s", kind, err)
    _scheduler(0, idle=False)
    conn.send(CommandReply(True, "standby"))
    try:
        config = conn.recv()
    except (EOFError, OSError):
        return  # the server let it go unused
    if isinstance(config, LoopConfig):
        _serve(config, conn, channel, steps, safety_block)


class StandbyLoop:
    """A loop process spawned before its session, so that a start does not wait for Python's
    imports and the kernels' warm-up (seconds on a loaded 2-core machine): taking it up costs
    the session's own short warm-up and the first tick.

    It warms up under ``SCHED_IDLE``, so spawning the next one beside a running session never
    takes that session's CPU. A :class:`LoopProcess` adopts it (``standby=``) when its ring
    sizes and step records match (:meth:`fits`); otherwise a fresh process is spawned.

    Args:
        frame_capacity, event_capacity: ring sizes of its state channel.
        step_records: whether it passes step records back (the server's sessions do).
        estimator: the estimator kind to warm up with the controllers.
    """

    def __init__(
        self,
        frame_capacity: int = 4096,
        event_capacity: int = 1024,
        step_records: bool = True,
        estimator: str | None = "augmented",
    ) -> None:
        self._ctx = SPAWN
        self.frame_capacity, self.event_capacity = frame_capacity, event_capacity
        self.step_records = step_records
        self.safety_block = SafetyBlock(self._ctx)
        self.channel = StateChannel(self._ctx, frame_capacity, event_capacity)
        self.steps: Any = self._ctx.Queue(maxsize=64) if step_records else None
        self.conn, child = self._ctx.Pipe(duplex=True)
        self.process: Any = self._ctx.Process(
            target=_standby,
            args=(child, self.channel, self.steps, self.safety_block, estimator),
            name="exotutor-loop-standby",
            daemon=True,
            watch_until_started=True,  # then its pipe's end says the server is gone
        )
        self.process.start()
        if self.process.pid is not None:
            _scheduler(self.process.pid, idle=True)
        child.close()
        self._ready = False
        self.taken = False

    def take(self) -> StandbyLoop:
        """Take it up, warm or still warming (it is then ahead of a fresh spawn all the same):
        back to the normal scheduler at once."""
        self.taken = True
        if self.process.pid is not None:
            _scheduler(self.process.pid, idle=False)
        return self

    @property
    def usable(self) -> bool:
        return self.process.is_alive() and not self.taken

    @property
    def ready(self) -> bool:
        """Warmed up and waiting (never blocks)."""
        if not self._ready and self.process.is_alive():
            with contextlib.suppress(EOFError, OSError):
                if self.conn.poll(0):
                    reply = self.conn.recv()
                    self._ready = isinstance(reply, CommandReply) and reply.ok
        return self._ready and self.process.is_alive() and not self.taken

    def fits(self, config: LoopConfig, step_records: bool) -> bool:
        return (
            config.frame_capacity == self.frame_capacity
            and config.event_capacity == self.event_capacity
            and step_records == self.step_records
        )

    def close(self) -> None:
        """Let an unused standby go (idempotent; one taken up is its session's to close)."""
        if self.taken:
            return
        self.taken = True
        with contextlib.suppress(OSError):
            self.conn.close()
        self.process.join(2.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(2.0)


def _offer(steps: Any) -> Callable[[StepRecord], None]:
    """Hand step records to the parent without ever waiting (a full queue drops the record)."""

    def put(record: StepRecord) -> None:
        with contextlib.suppress(queue.Full):
            steps.put_nowait(record)

    return put


def _serve(
    config: LoopConfig,
    conn: Connection,
    channel: StateChannel,
    steps: Any,
    safety_block: SafetyBlock | None = None,
) -> None:
    """The loop process: build, report ready, then tick and answer commands until Stop."""
    sys.setswitchinterval(config.switch_interval_s)
    if config.loop_cpu is not None:
        pin_to_cpu(config.loop_cpu)
    spool: SpoolWriter | None = None
    try:
        # Everything before the first tick (seconds of imports and compiled kernels, the
        # spool, the bus bring-up, a full collection) runs at the normal priority: under
        # SCHED_FIFO it held a CPU for 100+ ms, and on two cores another device's drive
        # emulator (FIFO 40, below every loop) then had no CPU to answer its own loop, whose
        # measurements went stale and whose drive lost the host's heartbeat.
        LOG.info("loop warm-up took %.2f s", warm_up(config))
        if config.warm_live_changes:
            LOG.info("live-change warm-up took %.2f s", warm_up_live_changes(config))
        spool = _open_spool(config)
        loop = config.build(
            channel,
            _offer(steps) if steps is not None else None,
            safety_block=safety_block,
            spool=spool,
        )
    except Exception as err:  # report any set-up failure to the parent, then exit
        if spool is not None:
            spool.close()
        conn.send(CommandReply(False, f"loop set-up failed: {err}"))
        return
    if config.lock_memory:
        lock_memory()
    gc.collect()  # the warm-up's garbage, before the session's heap is frozen
    if config.realtime_priority is not None:
        set_realtime_priority(config.realtime_priority)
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
        if spool is not None:  # after the plant is stopped: every row synced, marked closed
            spool.close()
        channel.write_status(loop.status())
        if steps is not None:  # exit even if the parent stopped reading step records
            steps.cancel_join_thread()


class LoopProcess:
    """A :class:`~controller.runtime.loop.RealTimeLoop` in a ``spawn``-ed process.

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
        safety_block: the e-stop word this process's loop reads every tick (default: a new,
            released one); the parent latches it with :meth:`SafetyBlock.set_estop`.
        standby: a ready :class:`StandbyLoop` to adopt instead of spawning a process (its
            e-stop word, channel and step queue become this one's: ``safety_block`` must be
            None).

    Raises:
        LoopProcessError: (from :meth:`start`) the process failed to build its session.
    """

    def __init__(
        self,
        config: LoopConfig,
        start_timeout_s: float = 60.0,
        step_records: bool = False,
        safety_block: SafetyBlock | None = None,
        standby: StandbyLoop | None = None,
    ) -> None:
        self.config = config
        self.start_timeout_s = start_timeout_s
        self._ctx = SPAWN
        self._standby = standby
        if standby is not None:
            if safety_block is not None or not standby.fits(config, step_records):
                raise LoopProcessError("this standby loop does not fit the configuration")
            standby.take()
            self.safety_block = standby.safety_block
            self.channel = standby.channel
            self._steps: Any = standby.steps
        else:
            self.safety_block = safety_block if safety_block is not None else SafetyBlock(self._ctx)
            self.channel = StateChannel(self._ctx, config.frame_capacity, config.event_capacity)
            self._steps = self._ctx.Queue(maxsize=64) if step_records else None
        self._conn: Connection | None = None
        self._process: Any = None
        self._lock = threading.Lock()
        self._close_lock = threading.Lock()
        self.ready = False
        """The process reported its session built (before: it may be terminated at once)."""
        self.last_reply: CommandReply | None = None

    def start(self) -> CommandReply:
        """Spawn the process (or hand a standby its configuration) and wait until its session
        is built (plant not started)."""
        if self._standby is not None:
            parent = self._standby.conn
            self._process = self._standby.process
            try:
                parent.send(self.config)
            except (OSError, BrokenPipeError) as err:
                raise LoopProcessError(f"the standby loop process is gone: {err!r}") from err
        else:
            parent, child = self._ctx.Pipe(duplex=True)
            self._process = self._ctx.Process(
                target=_serve,
                args=(self.config, child, self.channel, self._steps, self.safety_block),
                name="exotutor-loop",
                daemon=True,
                watch_until_started=True,  # then its pipe's end stops the plant (_Server.poll)
            )
            self._process.start()
            child.close()
        self._conn = parent
        try:
            if not parent.poll(self.start_timeout_s):
                raise LoopProcessError(f"loop process not ready within {self.start_timeout_s} s")
            reply: CommandReply = parent.recv()
            if reply.ok and reply.message == "standby":  # taken up while still warming up
                if not parent.poll(self.start_timeout_s):
                    raise LoopProcessError(
                        f"loop process not ready within {self.start_timeout_s} s"
                    )
                reply = parent.recv()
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
        self.ready = True
        return reply

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def exitcode(self) -> int | None:
        """The process's exit status once it has ended (``-N``: killed by signal N); None
        while it runs or after :meth:`close`."""
        return None if self._process is None else self._process.exitcode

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
        """Stop the session (zero torque) and end the process; idempotent, any thread.

        A process still warming up has no plant running: it is terminated at once instead of
        being asked (it reads no commands until it is ready).
        """
        with self._close_lock:
            process = self._process
            if process is None:
                return
            if self.ready and process.is_alive() and self._conn is not None:
                with contextlib.suppress(LoopProcessError):
                    self.command(Stop(), timeout_s)
                process.join(timeout_s)
            if process.is_alive():
                if self.ready:
                    LOG.error("loop process %s did not exit: terminating", process.pid)
                process.terminate()
                process.join(2.0)
            if process.is_alive():
                process.kill()
                process.join(2.0)
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            self._process = None

    def __enter__(self) -> LoopProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "LoopConfig",
    "LoopProcess",
    "LoopProcessError",
    "StandbyLoop",
]
