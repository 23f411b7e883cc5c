"""One running session in the server: its loop process, its recorder, and the pump between.

The loop runs in its own process (:class:`controller.runtime.loop_process.LoopProcess`): nothing the
web side does can delay a tick. The server's side of a session is one *pump* thread that,
every 20 ms, moves the new telemetry rows and safety events from the loop's shared memory
into the recorder, hands each finished step to a worker process that estimates the
patient's impedance (:mod:`backend.estimates`), and notices when the loop has ended by
itself (planned duration reached, or the process died: :class:`LoopDeath`, a ``loop_died``
safety event and an error in the log). Dashboard clients do not go through the pump: each reads the
shared memory with its own cursor (:meth:`SessionRuntime.reader`), so a slow client only
ever delays itself.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent import futures
from concurrent.futures import Future
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.estimates import estimate_step
from backend.frames import NoticeBoard, event_json
from controller.errors import ExotutorError
from controller.estimation.impedance_ls import StepImpedanceEstimate
from controller.runtime.alarms import EVENT_PRIORITY, STOP_KINDS, event_sentence
from controller.runtime.channel import TelemetryReader
from controller.runtime.commands import Command, CommandReply, LoopStatus, Start, Stop
from controller.runtime.loop_process import (
    LoopConfig,
    LoopProcess,
    LoopProcessError,
    StandbyLoop,
)
from controller.runtime.plant import PlantHealth
from controller.runtime.safety import SafetyLimits
from controller.runtime.safety_block import SafetyBlock
from controller.runtime.spool import spool_path
from controller.runtime.telemetry import TelemetryFrame
from controller.sim.scenario import Scenario
from controller.types import StepRecord
from sessions.db import Database
from sessions.formatting import format_number
from sessions.live_figures import LiveFigures
from sessions.outcomes import ceiling_of_params
from sessions.recorder import Recorder
from sessions.spool_import import store_key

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


@dataclass(frozen=True, slots=True)
class LoopDeath:
    """How a session's loop process ended when nobody asked it to (a signal, an exception, the
    kernel's out-of-memory killer, any exit before the planned end).

    Attributes:
        pid: the process's id.
        exit_code: its exit status for a plain exit (1: an uncaught exception), else None.
        signal: the signal's name (``SIGKILL``; the out-of-memory killer sends it too) for a
            process killed by one, else None.
        at: when the server noticed (UTC; the pump looks every 20 ms).
        t_s: the session's time at the loop's last tick, s.
    """

    pid: int | None
    exit_code: int | None
    signal: str | None
    at: datetime
    t_s: float

    @classmethod
    def of(cls, pid: int | None, status: int | None, t_s: float) -> LoopDeath:
        """From ``multiprocessing``'s exit status (``-N``: killed by signal N)."""
        if status is not None and status < 0:
            try:
                name = signal.Signals(-status).name
            except ValueError:
                name = str(-status)  # no name: its number
            return cls(pid, None, name, datetime.now(UTC), t_s)
        return cls(pid, status, None, datetime.now(UTC), t_s)

    @property
    def cause(self) -> str:
        """``signal SIGKILL``, ``exit code 1`` (the event's message)."""
        if self.signal is not None:
            return f"signal {self.signal}"
        return "exit code unknown" if self.exit_code is None else f"exit code {self.exit_code}"

    @property
    def sentence(self) -> str:
        """The vocabulary's line for it (the session's end reason)."""
        return event_sentence("loop_died", None, None, None, self.cause, format_number)

    def as_dict(self) -> dict[str, Any]:
        """As JSON: the socket's end message, the audit record."""
        return {
            "kind": "loop_died",
            "pid": self.pid,
            "exit_code": self.exit_code,
            "signal": self.signal,
            "cause": self.cause,
            "sentence": self.sentence,
            "at": self.at.isoformat(),
            "t_s": self.t_s,
        }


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
            ``died``: the loop process is gone, ``reason`` is then :attr:`LoopDeath.sentence`
            and :attr:`death` says how).
        on_run_state: called from the pump with ``(session_id, run_state)`` whenever the
            loop's run state changes by itself (a stop or the e-stop pauses it), so the stored
            state follows what the robot does.
        standby: a warmed-up loop process to take up (a start then costs well under a
            second); None, or one that does not fit: a process is spawned.
        spool_dir: where the loop process writes its spool of every frame and the recorder
            reads the store's rows from (:mod:`controller.runtime.spool`); None: no spool (the
            pump feeds the recorder from the shared memory).
    """

    def __init__(
        self,
        session_id: int,
        plan: SessionPlan,
        database: Database,
        on_end: Callable[[int, str, str], None] | None = None,
        on_run_state: Callable[[int, str], None] | None = None,
        standby: StandbyLoop | None = None,
        spool_dir: Path | None = None,
    ) -> None:
        self.session_id = session_id
        self.plan = plan
        self.database = database
        self._on_end = on_end
        self._on_run_state = on_run_state
        self._run_state_seen = ""
        setup = plan.scenario.setup
        self.setup = setup
        self._model = setup.leg_model()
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
            **_spool_options(spool_dir, session_id, database, setup.dt_s),
        )
        self.spool_path: Path | None = (
            None if config.spool_path is None else Path(config.spool_path)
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
        self.death: LoopDeath | None = None
        """How the loop process died, if it did (set before :attr:`ended`)."""
        self.k_user_est_nm_per_rad: NDArray[np.float64] | None = None
        self._estimates: list[Future[StepImpedanceEstimate | None]] = []
        self._estimates_lock = threading.Lock()
        self.recent_events: deque[tuple[int, str]] = deque(maxlen=RECENT_EVENTS)
        """(event number, message) of the latest safety events, for the dashboard."""
        self.recent_details: deque[tuple[int, dict[str, Any]]] = deque(maxlen=RECENT_EVENTS)
        """(event number, kind, joint, value, limit, t_s, message) of the same events: what a
        screen needs to say them in the vocabulary's words and to group repeats."""
        self._event_number = 0
        self.active_stop: dict[str, Any] | None = None
        self._reset_seen = False
        """Whether a safety reset came before: the next stop then re-triggered (``again``)."""
        self.figures = LiveFigures(
            setup.dt_s,
            setup.gait.speed_kmh,
            setup.exoskeleton.active_mask,
            ceiling_of_params(plan.scenario.controller_params),
        )
        """The session's steps, walking time, cadence, distance and assistance, counted by its
        recorder from every frame: what every screen shows (:mod:`sessions.live_figures`)."""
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
            spool=self.spool_path,
            figures=self.figures,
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

    def plant_health(self) -> PlantHealth | None:
        """The drives' state, heartbeat age and bus load as the loop last published them
        (None: a simulated plant, or a loop that has not published yet)."""
        return self.process.channel.plant_health()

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
                death = None
                if state != "finished":
                    tick = self.process.channel.status().tick
                    death = LoopDeath.of(
                        self.process.pid, self.process.exitcode, tick * self.setup.dt_s
                    )
                threading.Thread(target=self._ended_by_itself, args=(death,), daemon=True).start()
                return

    def _ended_by_itself(self, death: LoopDeath | None) -> None:
        if self.ended:
            return
        if death is not None:
            with self._end_lock:  # not beside a stop's end(): one drain at a time
                if self.ended:
                    return
                self._record_death(death)
        self.end()
        if self._on_end is not None:
            if death is None:
                self._on_end(self.session_id, "finished", "")
            else:
                self._on_end(self.session_id, "died", death.sentence)

    def _record_death(self, death: LoopDeath) -> None:
        """The loop's last rows and events, then its death: a ``loop_died`` safety event
        (message: the cause) and an error in the server's log."""
        self.death = death
        try:
            self._drain()
        except Exception:  # the death must be recorded even if its last batch is not
            LOG.exception("session %s: pump failed", self.session_id)
        self._event_number += 1
        self.recent_events.append((self._event_number, death.sentence))
        self._detail("loop_died", death.t_s, death.cause)
        if self.recorder is not None:
            with contextlib.suppress(ExotutorError):
                self.recorder.submit_safety_event("loop_died", death.t_s, message=death.cause)
        LOG.error(
            "session %s: the loop process (pid %s) died (%s) at t = %.3f s: its session is "
            "interrupted, no control program commands its joints",
            self.session_id,
            death.pid,
            death.cause,
            death.t_s,
        )

    def _detail(self, kind: str, t_s: float, message: str) -> None:
        """The details of a server-side event (no joint, value or limit)."""
        priority = EVENT_PRIORITY.get(kind)
        detail: dict[str, Any] = {"kind": kind, "priority": priority, "joint": None}
        detail |= {"value": None, "limit": None, "t_s": round(float(t_s), 4), "message": message}
        self.recent_details.append((self._event_number, detail))

    def end_notice(self) -> dict[str, Any]:
        """The telemetry socket's last message: ``{"type": "end", "detail", "cause"}`` (cause:
        :meth:`LoopDeath.as_dict` after a death, else None)."""
        if self.death is None:
            return {"type": "end", "detail": "the session's loop has ended", "cause": None}
        return {
            "type": "end",
            "detail": f"the session's loop has ended: {self.death.sentence}",
            "cause": self.death.as_dict(),
        }

    def _drain(self) -> None:
        if self._reader is None or self.recorder is None:
            return
        if not self.recorder.spooled:  # with a spool the recorder reads the frames itself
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
            if event.kind == "reset":  # a stop after it is a new one ("stopped again")
                self.active_stop = None
                self._reset_seen = True
            if event.kind in STOP_KINDS and self.active_stop is None:
                self.active_stop = {
                    "again": self._reset_seen,
                    "kind": event.kind,
                    "joint": event.joint or None,
                    "value": event.value if np.isfinite(event.value) else None,
                    "limit": event.limit if np.isfinite(event.limit) else None,
                    "t_s": event.t_s,
                    "message": event.message,
                }
            self._event_number += 1
            self.recent_events.append((self._event_number, event.message))
            self.recent_details.append((self._event_number, event_json(event)))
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
        self._detail(kind, t_s, message)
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


def _spool_options(
    spool_dir: Path | None, session_id: int, database: Database, dt_s: float
) -> dict[str, Any]:
    """The loop configuration's spool fields: the file, and the header's metadata (the store
    it belongs to, so a restart never imports it into another database)."""
    if spool_dir is None:
        return {}
    return {
        "spool_path": str(spool_path(spool_dir, session_id)),
        "session_id": session_id,
        "spool_meta": {"store": store_key(database), "dt_s": dt_s},
    }
