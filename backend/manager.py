"""The server's sessions: the store's records and the live loops, kept in step.

(Sessions a dead server left running are marked ``interrupted`` when the store is opened,
:func:`sessions.db.open_database`.)

Every action of the API that touches a session goes through :class:`SessionManager`, the
facade of the session coordinator. It owns the lifecycle (create, start, pause, resume,
stop, and the loops' own ends), changing the loop first (where a loop runs) and the store
second, so the store never says something the loop refused; it composes the three other
jobs, each an object with its own tests:

- :attr:`SessionManager.estop` (:class:`backend.estop.EStopService`): the global e-stop, its
  latch and the loops it reaches;
- :attr:`SessionManager.changes` (:class:`backend.live_changes.LiveChanges`): weights and
  controller changes while a session runs;
- :attr:`SessionManager.presence` (:class:`backend.presence.Presence`): the screens that
  control each session, hand-over and the link-loss policies.

Re-arm: a stop (the e-stop, or one of the session's own safety stops) pauses the loop at
zero torque; clearing it leaves the session ``paused``, and only Resume brings assistance
back, ramping in from zero over the loop's re-arm ramp. The stored state follows the loop's
(the runtime's pump reports each change it did not ask for).

Building a manager starts nothing (on an empty store it adds the device ``default`` from the
installation's settings, :mod:`backend.devices`): :meth:`SessionManager.open` starts the audit writer, the
link-loss watchdog and the standby loop process, :meth:`SessionManager.close` ends them.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.admission import Admission, Claim
from backend.devices import device_settings, ensure_default_device
from backend.errors import ConflictError
from backend.estop import AuditWriter, EStopLatch, EStopService
from backend.estop_forward import forward_in_background
from backend.fleet import Fleet, Peer
from backend.limits import InstallationLimits
from backend.live_changes import LiveChanges, active_joints, command_loop
from backend.plans import check_request, plan_for, scenario_document
from backend.presence import Presence
from backend.runtime import SessionRuntime, SessionRuntimeError
from backend.schemas import LinkLossIn, LiveStatus, SessionIn, SessionOut
from backend.security import Principal
from backend.settings import Settings
from controller.errors import ExotutorError
from controller.runtime.commands import Command, Pause, ResetSafety, Resume, SetAssistance
from controller.runtime.loop_process import StandbyLoop
from controller.sim.scenario import build_scenario
from sessions.db import Database, data_dir
from sessions.devices import device_for_session
from sessions.errors import NotFoundError
from sessions.models import DEFAULT_DEVICE, Patient, TherapySession, User
from sessions.repository import create_session, get_session, transition
from sessions.state import ACTIVE_STATES, SessionState

LOG = logging.getLogger(__name__)
WATCHDOG_PERIOD_S = 0.1
LATCHED = "the e-stop is latched: a therapist must reset it first"
LINK_LOSS_WATCHDOG = Principal(0, "link-loss watchdog", "admin")
"""Who a link-loss ``stop`` policy ends a session as (in its end reason and records)."""
LOOP_SUPERVISOR = "server"
"""The actor of a ``loop_died`` audit record (the server noticed; no person acted)."""


class _LoopActions:
    """The link-loss policies' hands on the manager's loops (none once a loop has ended)."""

    def __init__(self, manager: SessionManager) -> None:
        self._manager = manager

    def log_event(self, session_id: int, kind: str, message: str) -> None:
        runtime = self._manager.runtime(session_id)
        if runtime is not None:
            runtime.log_event(kind, message)

    def set_assistance(self, session_id: int, scale: float, ramp_s: float) -> None:
        runtime = self._manager.runtime(session_id)
        if runtime is not None:
            command_loop(runtime, SetAssistance(scale, ramp_s))

    def abort(self, session_id: int, reason: str) -> None:
        if self._manager.runtime(session_id) is None:
            return

        def stop() -> None:  # seconds of work: not in the watchdog's own thread
            try:
                self._manager.stop(
                    session_id, LINK_LOSS_WATCHDOG, reason=reason, state=SessionState.ABORTED
                )
            except ExotutorError as err:  # it ended meanwhile
                LOG.info("link-loss stop of session %s: %s", session_id, err)

        threading.Thread(target=stop, name=f"link-loss-{session_id}", daemon=True).start()


class SessionManager:
    """Sessions of one server process (create it in the app's lifespan, :meth:`open` it,
    :meth:`close` it).

    Args:
        settings: the server's settings.
        database: the store.
        latch: the e-stop latch (default: the one in the settings' data directory).
        audit: the audit writer (default: one on ``database``; :meth:`open` starts it).
        clock: monotonic seconds of the link-loss watch (tests inject their own).
        secret_key: the key that signs login tokens (the e-stop sent on to the other servers
            of the database carries a token signed with it; None: not sent on).
    """

    def __init__(
        self,
        settings: Settings,
        database: Database,
        *,
        latch: EStopLatch | None = None,
        audit: AuditWriter | None = None,
        clock: Callable[[], float] = time.monotonic,
        secret_key: str | None = None,
    ) -> None:
        self.settings = settings
        self.database = database
        self.secret_key = secret_key
        self.fleet = Fleet(settings, database)
        ensure_default_device(database, settings)  # the first start: the device ``default``
        self._runtimes: dict[int, SessionRuntime] = {}
        self._lock = threading.RLock()
        self.admission = Admission()
        self.limits = InstallationLimits.from_settings(settings)
        if latch is None:
            latch = EStopLatch(Path(settings.data_dir) if settings.data_dir else data_dir())
        self.audit = audit if audit is not None else AuditWriter(database)
        self.estop = EStopService(latch, self.audit)
        self.estop.on_heard = self.forward_press
        self.changes = LiveChanges(
            settings, database, self.limits, self.runtime, limits_of=self.limits_of
        )
        self.presence = Presence(_LoopActions(self), self.audit, clock)
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="link-loss", daemon=True)
        self._standby: StandbyLoop | None = None
        self._paused_for_store: set[int] = set()

    def open(self) -> SessionManager:
        """Start the audit writer, the link-loss watchdog and (if the settings ask for one)
        the standby loop process."""
        self.audit.start()
        self.fleet.open()
        self._watchdog.start()
        if self.settings.standby_loop:
            self._spawn_standby()
        return self

    def _spawn_standby(self) -> None:
        """A loop process warmed up ahead of the next start (at idle priority)."""
        if self._stop.is_set():
            return
        try:
            standby = StandbyLoop()
        except (OSError, ExotutorError) as err:
            LOG.warning("no standby loop process: %s", err)
            return
        with self._lock:
            old, self._standby = self._standby, standby
        if old is not None:
            old.close()

    def _take_standby(self) -> StandbyLoop | None:
        """The standby (warm, or still warming: ahead of a fresh spawn either way; the caller
        owns it), and spawn the next."""
        with self._lock:
            standby = self._standby
            if standby is None or not standby.usable:
                return None
            self._standby = None
        threading.Thread(target=self._spawn_standby, name="standby", daemon=True).start()
        return standby

    def _watch(self) -> None:
        while not self._stop.wait(WATCHDOG_PERIOD_S):
            try:
                self.presence.check(self.presence.clock())
            except Exception:
                LOG.exception("link-loss watchdog failed")
            try:
                self._follow_store_fault()
            except Exception:
                LOG.exception("store-fault watch failed")

    def _follow_store_fault(self) -> None:
        """``store_fault = "pause"``: while the store takes no writes, every running session
        pauses at zero torque (once per fault; Resume brings it back); when the store is back,
        the stored states follow the loops."""
        if self.settings.store_fault != "pause":
            return
        if not self.database.health.available:
            for session_id in self.running_ids():
                runtime = self.runtime(session_id)
                if session_id in self._paused_for_store or runtime is None:
                    continue
                if runtime.status().run_state != "running":
                    continue
                self._paused_for_store.add(session_id)
                try:
                    command_loop(runtime, Pause())
                except ConflictError as err:
                    LOG.error("session %s: not paused on the store fault: %s", session_id, err)
                    continue
                runtime.log_event(
                    "store_fault_pause",
                    "paused at zero torque: the database is unavailable and recording is "
                    "suspended (store_fault = pause); resume once it is back",
                )
        elif self._paused_for_store:
            for session_id in sorted(self._paused_for_store):
                runtime = self.runtime(session_id)
                if runtime is not None:
                    self._loop_state(session_id, runtime.status().run_state)
            self._paused_for_store.clear()

    def forward_press(self, by: str) -> None:
        """Send a press this server took without a reply of its own to carry the peers'
        answers (the button, the listener's door, the socket) on to the other servers of the
        database, from a thread; a server not reached is audited
        (``estop_not_forwarded``)."""
        if self.secret_key is None:
            return

        def missed(results: dict[str, dict[str, Any]]) -> None:
            self.audit.submit(by, "estop_not_forwarded", "all sessions", {"servers": results})

        forward_in_background(self.fleet, self.secret_key, by, missed)

    # -- reading ----------------------------------------------------------------------------

    def settings_of(self, session: TherapySession) -> Settings:
        """The settings ``session`` runs under: its device's (the server's where it has none)."""
        device = session.device
        return self.settings if device is None else device_settings(self.settings, device)

    def limits_of(self, session: TherapySession) -> InstallationLimits:
        """The installation limits of ``session``'s device."""
        return InstallationLimits.from_settings(self.settings_of(session))

    def runtime(self, session_id: int) -> SessionRuntime | None:
        with self._lock:
            return self._runtimes.get(session_id)

    def running_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._runtimes)

    def require_session(self, session_id: int) -> Peer | None:
        """The other server the session runs on (None: this one).

        Raises:
            NotFoundError: an unknown session id.
        """
        with self.database.session() as db:
            return self.fleet.session_owner(get_session(db, session_id))

    def viewed_session(self) -> int | None:
        """The session the 3D view shows: the most recently started one still running."""
        with self._lock:
            return max(self._runtimes, default=None)

    def live(self, session_id: int) -> LiveStatus | None:
        rt = self.runtime(session_id)
        if rt is None:
            return None
        s = rt.status()
        return LiveStatus(
            run_state=s.run_state,
            safety_state=s.safety_state,
            tick=s.tick,
            step=s.step,
            misses=s.misses,
            assistance_scale=s.assistance_scale,
            link_loss=self.presence.link_loss(session_id),
            stop=rt.active_stop if s.safety_state in ("stopped", "estop") else None,
            controllers=self.presence.controllers(session_id),
            dropped_frames=rt.recorder.stats.dropped if rt.recorder is not None else 0,
            figures=rt.figures.snapshot(s.assistance_scale > 0.0),
        )

    def describe(self, session: TherapySession) -> SessionOut:
        stored = dict(session.scenario or {})
        params = dict(session.controller_params)
        owner = self.fleet.session_owner(session)
        return SessionOut(
            id=session.id,
            patient_id=session.patient_id,
            state=session.state,
            plant=session.plant,
            device=session.device.name if session.device is not None else None,
            preset=session.preset,
            exoskeleton=session.exoskeleton_configuration,
            controller={"kind": session.controller_kind, **params},
            alpha=params.get("alpha"),
            beta=params.get("beta"),
            speed_kmh=stored.get("speed_kmh"),
            duration_s=stored.get("duration_s"),
            created_at=session.created_at,
            started_at=session.started_at,
            ended_at=session.ended_at,
            end_reason=session.end_reason,
            recorded_frames=session.recorded_frames,
            dropped_frames=session.dropped_frames,
            live=self.live(session.id),
            server=owner.name if owner is not None else self.fleet.name,
            server_url=owner.url if owner is not None else self.fleet.url,
            read_only=owner is not None,
            figures=session.figures,
        )

    # -- creating ---------------------------------------------------------------------------

    def create(self, db: Session, body: SessionIn, principal: Principal) -> TherapySession:
        """A ``created`` session from an API request (validated through the core).

        Raises:
            NotFoundError: no such patient.
            ForbiddenError: a therapist asking for what only a researcher may set.
            ConfigError: anything the scenario or the controller refuses.
        """
        patient = db.get(Patient, body.patient_id)
        if patient is None:
            raise NotFoundError(f"patient {body.patient_id} does not exist")
        check_request(body, principal)
        device = device_for_session(db, patient.site_id, body.device)
        limits = InstallationLimits.from_settings(device_settings(self.settings, device))
        raw = scenario_document(body, patient, self.settings)
        scenario = build_scenario(raw)
        active = active_joints(scenario.setup.exoskeleton.active_mask)
        tables = dict(body.scenario or {})
        if body.rom_deg:  # the patient's range of motion, as the scenario's safety table has it
            tables["safety"] = {**dict(tables.get("safety") or {}), "rom_deg": body.rom_deg}
        limits.check_scenario(tables, active)
        limits.check_controller(
            {k: v for k, v in body.controller.model_dump().items() if k != "kind"}, active
        )
        link = body.link_loss or LinkLossIn(
            policy=self.settings.link_loss_policy,
            timeout_s=self.settings.link_loss_timeout_s,
            ramp_s=self.settings.link_loss_ramp_s,
        )
        raw.pop("controller", None)
        session = create_session(
            db,
            patient,
            controller_kind=scenario.controller_kind,
            controller_params=dict(scenario.controller_params),
            exoskeleton_configuration=body.exoskeleton,
            plant="sim" if device.plant == "sim" else "can",
            therapist=db.get(User, principal.user_id),
            preset=body.preset,
            scenario={
                "raw": raw,
                "duration_s": body.duration_s,
                "speed_kmh": body.speed_kmh,
                "participation": body.participation,
                "seed": body.seed,
                "link_loss": link.model_dump(),
            },
        )
        session.device_id = device.id
        db.flush()
        return session

    # -- lifecycle --------------------------------------------------------------------------

    def start(self, session_id: int, principal: Principal) -> None:
        """Start a created session: it is ``starting`` when this returns (well within a
        second) and turns ``running`` by itself once its loop ticks; stop and the e-stop reach
        it all along (its loop reads the e-stop word from its first tick).

        Raises:
            ConflictError: the e-stop is latched, too many sessions run, the patient or the
                device is in another live session (:mod:`backend.admission`), or not
                ``created``.
            NotFoundError: no such session.
        """
        if self.estop.latched:
            raise ConflictError(LATCHED)
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            if session.state != SessionState.CREATED.value:
                raise ConflictError(
                    f"session {session_id} is {session.state}: only a created session can start"
                )
            self.fleet.require_here(session)  # ConflictError naming the device's server
            device = session.device
            settings = self.settings_of(session)
            plan = plan_for(session, settings)
            link = LinkLossIn.model_validate(dict(session.scenario or {}).get("link_loss", {}))
            name = DEFAULT_DEVICE if device is None else device.name
            claim = Claim(session_id, session.patient_id, name, settings.plant)
        with self._lock:
            if session_id in self._runtimes:
                raise ConflictError(f"session {session_id} is already starting")
            if len(self._runtimes) >= self.settings.max_running_sessions:
                raise ConflictError(
                    f"{len(self._runtimes)} sessions are running: at most "
                    f"{self.settings.max_running_sessions} may run at once"
                )
            self.admission.claim(claim)  # ConflictError: the patient or the device is live
            try:
                runtime = SessionRuntime(
                    session_id,
                    plan,
                    self.database,
                    on_end=self._ended,
                    on_run_state=self._loop_state,
                    standby=self._take_standby(),
                    spool_dir=self.settings.spool_dir(),
                )
            except BaseException:
                self.admission.release(session_id)
                raise
            if not self.estop.attach(session_id, runtime.safety_block):  # refused, or reached
                runtime.end()
                self.admission.release(session_id)
                raise ConflictError(LATCHED)
            self._runtimes[session_id] = runtime
            self.presence.watch(session_id, link)
        try:
            with self.database.transaction() as db:
                transition(db, session_id, SessionState.STARTING)
        except ExotutorError:
            self._forget(session_id)
            raise
        self.audit.submit(principal.username, "start", f"session {session_id}", {})
        threading.Thread(
            target=self._bring_up,
            args=(session_id, runtime),
            name=f"start-{session_id}",
            daemon=True,
        ).start()

    def _bring_up(self, session_id: int, runtime: SessionRuntime) -> None:
        """Spawn the loop and mark the session running at its first tick (own thread)."""
        try:
            runtime.start()
            if not runtime.wait_started(timeout_s=30.0) and not runtime.ended:
                raise SessionRuntimeError(f"session {session_id}: the loop did not tick")
        except (SessionRuntimeError, ExotutorError) as err:
            ours = self._forget(session_id) is runtime
            runtime.end()
            if ours:
                self._end_in_store(session_id, SessionState.ABORTED, str(err))
            LOG.error("session %s did not start: %s", session_id, err)
            return
        with self.database.transaction() as db:
            if get_session(db, session_id).state == SessionState.STARTING.value:
                transition(db, session_id, SessionState.RUNNING)
        if runtime.status().run_state == "paused":  # an e-stop during the warm-up: re-armed
            self._loop_state(session_id, "paused")

    def pause(self, session_id: int, principal: Principal) -> None:
        self._command_and_transition(session_id, Pause(), SessionState.PAUSED)
        self._log(session_id, "paused", f"paused by {principal.username}: zero torque")

    def resume(self, session_id: int, principal: Principal) -> None:
        """Assist again, ramping in from zero (refused while a stop or the e-stop holds)."""
        if self.estop.latched:
            raise ConflictError(LATCHED)
        message = self._command_and_transition(session_id, Resume(), SessionState.RUNNING)
        self._log(session_id, "resumed", f"resumed by {principal.username}: {message}")

    def _log(self, session_id: int, kind: str, message: str) -> None:
        runtime = self.runtime(session_id)
        if runtime is not None:
            runtime.log_event(kind, message)

    def _loop_state(self, session_id: int, run_state: str) -> None:
        """The loop paused (a stop) or runs: the store follows, off the pump's thread."""
        target = SessionState.PAUSED if run_state == "paused" else SessionState.RUNNING

        def follow() -> None:
            try:
                with self.database.transaction() as db:
                    current = get_session(db, session_id).state
                    if current != target and current in (SessionState.RUNNING, SessionState.PAUSED):
                        transition(db, session_id, target)
            except ExotutorError as err:  # it ended or changed meanwhile
                LOG.info("session %s: stored state not followed: %s", session_id, err)

        threading.Thread(target=follow, name=f"state-{session_id}", daemon=True).start()

    def stop(
        self,
        session_id: int,
        principal: Principal,
        reason: str | None = None,
        state: SessionState = SessionState.COMPLETED,
    ) -> None:
        """End a session: zero torque, the rest of its telemetry stored, ``state``
        (``aborted`` if it never started).

        Raises:
            ConflictError: the session has already ended.
        """
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            current = session.state
        if current == SessionState.CREATED.value:
            with self.database.transaction() as db:
                transition(
                    db,
                    session_id,
                    SessionState.ABORTED,
                    reason=reason or f"cancelled by {principal.username}",
                )
            return
        runtime = self._forget(session_id)
        if runtime is None:
            raise ConflictError(f"session {session_id} is {current}: it has already ended")
        runtime.end()
        if current == SessionState.STARTING.value:
            state = SessionState.ABORTED  # it never assisted
        self._end_in_store(session_id, state, reason or f"stopped by {principal.username}")

    def _command_and_transition(
        self, session_id: int, command: Command, target: SessionState
    ) -> str:
        runtime = self._require_runtime(session_id)
        with self.database.transaction() as db:  # refuse an illegal change before the loop acts
            session = get_session(db, session_id)
            if target.value == session.state:
                raise ConflictError(f"session {session_id} is already {session.state}")
            if session.state == SessionState.STARTING.value:
                raise ConflictError(
                    f"session {session_id} is starting: wait until it runs (stop and the "
                    "e-stop act at once)"
                )
        message = self._send(runtime, command)
        with self.database.transaction() as db:
            if get_session(db, session_id).state != target.value:  # the pump may have followed
                transition(db, session_id, target)
        return message

    def _ended(self, session_id: int, how: str, reason: str) -> None:
        """A loop ended by itself (from the runtime's thread): ``finished`` completes the
        session; ``died`` interrupts it with its cause (``reason``, the vocabulary's
        ``loop_died`` sentence) and writes a ``loop_died`` audit record (the runtime has already
        written the safety event and the log line)."""
        runtime = self._forget(session_id)
        if runtime is None:
            return
        if how == "finished":
            duration = runtime.plan.duration_s
            self._end_in_store(
                session_id, SessionState.COMPLETED, f"planned duration of {duration:g} s reached"
            )
            return
        death = runtime.death
        self.audit.submit(
            LOOP_SUPERVISOR,
            "loop_died",
            f"session {session_id}",
            death.as_dict() if death is not None else {"cause": reason},
        )
        self._end_in_store(
            session_id, SessionState.INTERRUPTED, reason or "the loop process ended unexpectedly"
        )

    def _end_in_store(self, session_id: int, state: SessionState, reason: str) -> None:
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            if session.state in ACTIVE_STATES:
                transition(db, session_id, state, reason=reason)

    def _forget(self, session_id: int) -> SessionRuntime | None:
        with self._lock:
            self.presence.forget(session_id)
            self.estop.detach(session_id)
            self.admission.release(session_id)
            return self._runtimes.pop(session_id, None)

    def _require_runtime(self, session_id: int) -> SessionRuntime:
        runtime = self.runtime(session_id)
        if runtime is None:
            with self.database.transaction() as db:
                state = get_session(db, session_id).state  # NotFoundError for an unknown id
            raise ConflictError(f"session {session_id} is {state}: its loop is not running")
        return runtime

    def _send(self, runtime: SessionRuntime, command: Command) -> str:
        """The loop's message on taking ``command``.

        Raises:
            ConflictError: the loop is gone, or it refused.
        """
        reply = command_loop(runtime, command)
        if not reply.ok:
            raise ConflictError(reply.message)
        return reply.message

    # -- a session's own safety stops ---------------------------------------------------------

    def safety_reset(self, session_id: int, reason: str, principal: Principal) -> str:
        """Clear one session's own safety stops (range of motion, velocity, drive fault …),
        never the e-stop, which only its reset clears (:meth:`backend.estop.EStopService.reset`).

        Raises:
            ConflictError: the session's loop is not running, or it refused.
        """
        runtime = self._require_runtime(session_id)
        message = self._send(runtime, ResetSafety())
        self.audit.submit(
            principal.username,
            "safety_reset",
            f"session {session_id}",
            {"reason": reason, "result": message},
        )
        return message

    # -- shutdown ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop every loop (zero torque) and mark its session interrupted."""
        self._stop.set()
        self.fleet.close()
        with self._lock:
            standby, self._standby = self._standby, None
        if standby is not None:
            standby.close()
        self.audit.close()
        self.estop.close()
        for session_id in self.running_ids():
            runtime = self._forget(session_id)
            if runtime is None:
                continue
            runtime.end()
            self._end_in_store(
                session_id, SessionState.INTERRUPTED, "the server shut down while it ran"
            )
