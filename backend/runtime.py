"""One running session in the server: its loop process, its recorder, and the pump between.

The loop runs in its own process (:class:`controller.runtime.loop_process.LoopProcess`): nothing the
web side does can delay a tick. The server's side of a session is one *pump* thread that,
every 20 ms, moves the new telemetry rows and safety events from the loop's shared memory
into the recorder, hands each finished step to a worker process that estimates the
patient's impedance (:mod:`backend.estimates`), and notices when the loop has ended by
itself (planned duration reached, or the process died). Dashboard clients do not go through the pump: each reads the
shared memory with its own cursor (:meth:`SessionRuntime.reader`), so a slow client only
ever delays itself.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent import futures
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.estimates import estimate_step
from backend.frames import NoticeBoard
from controller.errors import ExotutorError
from controller.estimation.impedance_ls import StepImpedanceEstimate
from controller.runtime.channel import TelemetryReader
from controller.runtime.commands import Command, CommandReply, LoopStatus, Start, Stop
from controller.runtime.loop_process import (
    LoopConfig,
    LoopProcess,
    LoopProcessError,
    StandbyLoop,
)
from controller.runtime.safety import STOP_KINDS, SafetyLimits
from controller.runtime.safety_block import SafetyBlock
from controller.runtime.telemetry import TelemetryFrame
from controller.sim.scenario import Scenario
from controller.sim.simulator import SimulatedLeg
from controller.types import StepRecord
from sessions.db import Database
from sessions.recorder import Recorder

LOG = logging.getLogger(__name__)

PUMP_PERIOD_S = 0.02
START_TIMEOUT_S = 180.0
"""A first session on a fresh install compiles the numba kernels in its warm-up."""
RECENT_EVENTS = 50
ESTIMATE_WAIT_S = 10.0
"""At a session's end, how long its last steps' estimates may take to reach the record."""
RECORDER_QUEUE_S = 12.0
"""Telemetry the recorder may hold while its writer is held up (a locked database): sized in
time, so seconds of delay cost no frame."""


@dataclass(frozen=True, slots=True)
class SessionPlan:
    """What a session's loop is built from (stored with the session, rebuilt at start)."""

    scenario: Scenario
    duration_s: float
    plant: str
    plant_options: Mapping[str, Any]
    estimator: str = "augmented"
    realtime_priority: int | None = None
    safety: SafetyLimits | None = None
    """The supervisor's limits (the installation's, lowered by the session); None: defaults."""

    @property
    def max_ticks(self) -> int:
        return max(1, round(self.duration_s * self.scenario.setup.control_rate_hz))


class SessionRuntimeError(ExotutorError):
    """A session's loop could not be started or refused a command."""


class SessionRuntime:
    """A live session: start it, send it commands, read it, end it.

    Args:
        session_id: the stored session.
        plan: what to run.
        database: where the recorder writes.
        on_end: called once, from any thread, with ``(session_id, run_state, reason)``
            when the loop has ended by itself (``finished``: the planned duration is done;
            ``died``: the loop process is gone).
        on_run_state: called from the pump with ``(session_id, run_state)`` whenever the
            loop's run state changes by itself (a stop or the e-stop pauses it), so the stored
            state follows what the robot does.
        standby: a warmed-up loop process to take up (a start then costs well under a
            second); None, or one that does not fit: a process is spawned.
    """

    def __init__(
        self,
        session_id: int,
        plan: SessionPlan,
        database: Database,
        on_end: Callable[[int, str, str], None] | None = None,
        on_run_state: Callable[[int, str], None] | None = None,
        standby: StandbyLoop | None = None,
    ) -> None:
        self.session_id = session_id
        self.plan = plan
        self.database = database
        self._on_end = on_end
        self._on_run_state = on_run_state
        self._run_state_seen = ""
        setup = plan.scenario.setup
        self.setup = setup
        self._model = SimulatedLeg(setup).model
        config = LoopConfig(
            setup=setup,
            plant=plan.plant,
            plant_options=dict(plan.plant_options),
            controller=plan.scenario.controller_kind,
            controller_params=dict(plan.scenario.controller_params),
            estimator=plan.estimator,
            safety=plan.safety,
            max_ticks=plan.max_ticks,
            realtime_priority=plan.realtime_priority,
        )
        if standby is not None and standby.usable and standby.fits(config, True):
            self.process = LoopProcess(
                config, start_timeout_s=START_TIMEOUT_S, step_records=True, standby=standby
            )
        else:
            if standby is not None:
                standby.close()
            self.process = LoopProcess(
                config,
                start_timeout_s=START_TIMEOUT_S,
                step_records=True,
                safety_block=SafetyBlock(),
            )
        self.safety_block = self.process.safety_block
        """The e-stop word its loop reads every tick (the manager writes it, nothing waits)."""
        self.recorder: Recorder | None = None
        self._reader: TelemetryReader | None = None
        self._reader_lost = 0
        self._pump: threading.Thread | None = None
        self._stop_pump = threading.Event()
        self._end_lock = threading.Lock()
        self.ended = False
        self.k_user_est_nm_per_rad: NDArray[np.float64] | None = None
        self._estimates: list[Future[StepImpedanceEstimate | None]] = []
        self._estimates_lock = threading.Lock()
        self.recent_events: deque[tuple[int, str]] = deque(maxlen=RECENT_EVENTS)
        """(event number, message) of the latest safety events, for the dashboard."""
        self._event_number = 0
        self.active_stop: dict[str, Any] | None = None
        self.notices = NoticeBoard(setup.exoskeleton.active_joints)
        """The low-priority notices standing (ROM warnings, until their hysteresis clears)."""
        """The stop that holds the session at zero torque (its first event), or None."""

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> CommandReply:
        """Spawn the loop, start recording, start ticking (blocking: seconds).

        Raises:
            SessionRuntimeError: the loop process or its plant did not come up (nothing runs then).
        """
        try:
            self.process.start()
        except LoopProcessError as err:
            raise SessionRuntimeError(
                f"session {self.session_id}: the loop did not start: {err}"
            ) from err
        if self.ended:  # stopped while its process was starting
            self.process.close()
            raise SessionRuntimeError(f"session {self.session_id}: stopped while starting")
        self._reader = self.process.reader(from_start=True)
        rate_hz = self.setup.control_rate_hz
        self.recorder = Recorder(
            self.database,
            self.session_id,
            capacity_frames=min(100_000, round(RECORDER_QUEUE_S * rate_hz)),
        ).start()
        self._reader_lost = 0
        self._pump = threading.Thread(
            target=self._run_pump, name=f"pump-{self.session_id}", daemon=True
        )
        self._pump.start()
        reply = self.command(Start())
        if not reply.ok:
            self.end()
            raise SessionRuntimeError(f"session {self.session_id}: {reply.message}")
        return reply

    def command(self, command: Command, timeout_s: float = 5.0) -> CommandReply:
        """Send a command to the loop (it acts at the next tick boundary).

        Raises:
            SessionRuntimeError: the loop process is gone or did not answer.
        """
        try:
            return self.process.command(command, timeout_s)
        except LoopProcessError as err:
            raise SessionRuntimeError(f"session {self.session_id}: {err}") from err

    def status(self) -> LoopStatus:
        return self.process.status()

    def reader(self) -> TelemetryReader:
        """A cursor of one's own on the live telemetry (starting now)."""
        return self.process.reader()

    def latest_frame(self) -> TelemetryFrame | None:
        return self.process.channel.latest_frame()

    def end(self) -> None:
        """Stop the loop (zero torque), store what is left, release everything (idempotent)."""
        with self._end_lock:
            if self.ended:
                return
            self.ended = True
        try:
            if self.process.alive and self.process.ready:
                self.command(Stop())
        except SessionRuntimeError as err:
            LOG.warning("%s", err)
        self.process.close()
        self._stop_pump.set()
        if self._pump is not None and self._pump is not threading.current_thread():
            self._pump.join(10.0)
        self._drain()
        self._wait_estimates()
        if self.recorder is not None:
            try:
                self.recorder.close()
            except ExotutorError:
                LOG.exception("session %s: the recorder lost data", self.session_id)

    # -- the pump ---------------------------------------------------------------------------

    def _run_pump(self) -> None:
        while not self._stop_pump.wait(PUMP_PERIOD_S):
            try:
                self._drain()
            except Exception:  # never let one bad batch stop the recording
                LOG.exception("session %s: pump failed", self.session_id)
            status = self.process.channel.status()
            state = status.run_state
            if status.safety_state not in ("stopped", "estop"):
                self.active_stop = None
            if state != self._run_state_seen:
                self._run_state_seen = state
                if self._on_run_state is not None and state in ("running", "paused"):
                    self._on_run_state(self.session_id, state)
            if state == "finished" or not self.process.alive:
                reason = "finished" if state == "finished" else "died"
                threading.Thread(target=self._ended_by_itself, args=(reason,), daemon=True).start()
                return

    def _ended_by_itself(self, reason: str) -> None:
        if self.ended:
            return
        self.end()
        if self._on_end is not None:
            self._on_end(self.session_id, reason, "")

    def _drain(self) -> None:
        if self._reader is None or self.recorder is None:
            return
        rows = self._reader.read()
        lost = self._reader.dropped - self._reader_lost
        if lost > 0 and len(rows):  # the pump fell a whole ring behind: say where
            self._reader_lost += lost
            dt = self.setup.dt_s
            first_t = float(rows[0][0])
            self.recorder.note_lost(lost, first_t - lost * dt, first_t - dt)
        for row in rows:
            self.recorder.submit_packed(row)
        for event in self._reader.events():
            if event.kind in STOP_KINDS and self.active_stop is None:
                self.active_stop = {
                    "kind": event.kind,
                    "joint": event.joint or None,
                    "value": event.value if np.isfinite(event.value) else None,
                    "limit": event.limit if np.isfinite(event.limit) else None,
                    "t_s": event.t_s,
                    "message": event.message,
                }
            self._event_number += 1
            self.recent_events.append((self._event_number, event.message))
            self.notices.update(event)
            self.recorder.submit_safety_event(
                event.kind,
                event.t_s,
                joint=event.joint or None,
                value=event.value if np.isfinite(event.value) else None,
                limit=event.limit if np.isfinite(event.limit) else None,
                message=event.message,
            )
        for record in self.process.step_records():
            self._estimate(record)

    def _estimate(self, record: StepRecord) -> None:
        """The patient's impedance from one finished step, stored with that step: estimated
        in the server's worker process (:mod:`backend.estimates`), never on this thread."""
        future = estimate_step(record, self._model, self.setup.exoskeleton, self._estimated(record))
        if future is not None:
            with self._estimates_lock:
                self._estimates = [f for f in self._estimates if not f.done()] + [future]

    def _estimated(self, record: StepRecord) -> Callable[[StepImpedanceEstimate | None], None]:
        def store(est: StepImpedanceEstimate | None) -> None:
            if est is None:
                return
            k = np.asarray(est.stiffness_nm_per_rad, float)
            b = np.asarray(est.damping_nms_per_rad, float)
            self.k_user_est_nm_per_rad = k
            if self.recorder is not None:
                with contextlib.suppress(ExotutorError):  # closed: the session has ended
                    self.recorder.submit_patient_estimate(
                        record.index, np.nan_to_num(k), np.nan_to_num(b)
                    )

        return store

    def _wait_estimates(self, timeout_s: float = ESTIMATE_WAIT_S) -> None:
        """The last steps' estimates into the record before it closes (bounded)."""
        with self._estimates_lock:
            pending = list(self._estimates)
        if pending:
            futures.wait(pending, timeout_s)

    def log_event(self, kind: str, message: str) -> None:
        """A server-side event (link loss ...) into the session's safety record."""
        t_s = self.status().tick * self.setup.dt_s
        self._event_number += 1
        self.recent_events.append((self._event_number, message))
        if self.recorder is not None:
            self.recorder.submit_safety_event(kind, t_s, message=message)
        LOG.warning("session %s: %s", self.session_id, message)

    def wait_started(self, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.status().tick > 0:
                return True
            time.sleep(0.01)
        return False
