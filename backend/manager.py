"""The server's sessions: the store's records and the live loops, kept in step.

(Sessions a dead server left running are marked ``interrupted`` when the store is opened,
:func:`sessions.db.open_database`.)

Every action of the API that touches a session goes through :class:`SessionManager`, which
changes the loop first (where a loop runs) and the store second, so the store never says
something the loop refused. It also holds the global e-stop latch and the link-loss
watchdog.

Re-arm: a stop (the e-stop, or one of the session's own safety stops) pauses the loop at
zero torque; clearing it leaves the session ``paused``, and only Resume brings assistance
back, ramping in from zero over the loop's re-arm ramp. The stored state follows the loop's
(the runtime's pump reports each change it did not ask for).

Control: each dashboard socket opened with ``control=true`` (the default) is a controlling
client; it names its screen with ``device=…`` (kept across a page reload). A socket opened
with ``control=false`` observes: it sees everything and may press the e-stop, but changes
nothing. Hand-over is explicit: a ``take_control`` message makes that socket the session's
only controlling client, and the others are told and become observers.

Link loss: a session's *controlling clients* are the dashboard WebSockets open on it. Each
must send a message (a heartbeat will do) at least every ``timeout_s``. Once a session has
had a controlling client, and every one of them has been silent or gone for longer than
``timeout_s``, the session's policy runs and is logged in its safety record: ``hold`` keeps
the assistance as it is, ``ramp`` scales the robot's torque and stiffness down to zero
(transparent) over ``ramp_s`` and back up over ``ramp_s`` when a client returns, ``stop``
ends the session (aborted). A session driven only by REST calls (scripts) never arms it.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from backend.estop import AuditWriter, EStopLatch
from backend.limits import InstallationLimits
from backend.plans import (
    check_request,
    check_weights_for_role,
    plan_for,
    scenario_document,
    takes_weights,
)
from backend.runtime import SessionRuntime, SessionRuntimeError
from backend.schemas import LinkLossIn, LiveStatus, SessionIn, SessionOut
from backend.security import Principal
from backend.settings import Settings
from backend.throttle import TokenBucket
from controller.errors import ConfigError, ExotutorError
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import CONFIGURATIONS, JointMode
from controller.runtime.commands import (
    Command,
    CommandReply,
    Pause,
    ResetSafety,
    Resume,
    SetAssistance,
    SetControllerParams,
    SetWeights,
)
from controller.runtime.loop_process import StandbyLoop
from controller.sim.scenario import build_scenario
from sessions.db import Database, data_dir
from sessions.errors import NotFoundError
from sessions.models import AuditRecord, ParameterChange, Patient, TherapySession, User
from sessions.repository import (
    change_parameter,
    create_session,
    effective_parameters,
    get_session,
    transition,
)
from sessions.state import SessionState

LOG = logging.getLogger(__name__)
WATCHDOG_PERIOD_S = 0.1
LATCH_REPLY_WAIT_S = 0.1
"""Longest an e-stop's reply waits for the latch's fsync (it says whether it was done)."""


def _active_joints(mask: Any) -> dict[str, bool]:
    return dict(zip(JOINTS, (bool(a) for a in mask), strict=True))


class ConflictError(ExotutorError):
    """The request is well-formed but the session's state does not allow it (HTTP 409)."""


@dataclass
class _Client:
    session_id: int
    username: str
    last_seen: float
    device: str = ""
    controlling: bool = True
    demoted_by: str = ""


@dataclass
class _LinkState:
    policy: LinkLossIn
    armed: bool = False
    lost: bool = False
    last_seen: float = field(default_factory=time.monotonic)


class SessionManager:
    """Sessions of one server process (create it in the app's lifespan; :meth:`close` it)."""

    def __init__(self, settings: Settings, database: Database) -> None:
        self.settings = settings
        self.database = database
        self._runtimes: dict[int, SessionRuntime] = {}
        self._links: dict[int, _LinkState] = {}
        self._clients: dict[int, _Client] = {}
        self._client_ids = itertools.count(1)
        self._budgets: dict[int, TokenBucket] = {}
        self._lock = threading.RLock()
        self.limits = InstallationLimits.from_settings(settings)
        self.latch = EStopLatch(Path(settings.data_dir) if settings.data_dir else data_dir())
        self.audit = AuditWriter(database)
        self._latch_writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="estop-latch")
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="link-loss", daemon=True)
        self._watchdog.start()
        self._standby: StandbyLoop | None = None
        if settings.standby_loop:
            self._spawn_standby()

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

    # -- reading ----------------------------------------------------------------------------

    @property
    def estop_latched(self) -> bool:
        """The global e-stop latch (kept on disk: it survives a restart)."""
        return self.latch.latched

    def runtime(self, session_id: int) -> SessionRuntime | None:
        with self._lock:
            return self._runtimes.get(session_id)

    def running_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._runtimes)

    def require_session(self, session_id: int) -> None:
        """Raises NotFoundError for an unknown session id."""
        with self.database.transaction() as db:
            get_session(db, session_id)

    def viewed_session(self) -> int | None:
        """The session the 3D view shows: the most recently started one still running."""
        with self._lock:
            return max(self._runtimes, default=None)

    def live(self, session_id: int) -> LiveStatus | None:
        rt = self.runtime(session_id)
        if rt is None:
            return None
        s = rt.status()
        link = self._links.get(session_id)
        return LiveStatus(
            run_state=s.run_state,
            safety_state=s.safety_state,
            tick=s.tick,
            step=s.step,
            misses=s.misses,
            assistance_scale=s.assistance_scale,
            link_loss=None if link is None else ("lost" if link.lost else "ok"),
            stop=rt.active_stop if s.safety_state in ("stopped", "estop") else None,
            controllers=self.controllers(session_id),
            dropped_frames=rt.recorder.stats.dropped if rt.recorder is not None else 0,
        )

    def describe(self, session: TherapySession) -> SessionOut:
        stored = dict(session.scenario or {})
        params = dict(session.controller_params)
        return SessionOut(
            id=session.id,
            patient_id=session.patient_id,
            state=session.state,
            plant=session.plant,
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
        raw = scenario_document(body, patient, self.settings)
        scenario = build_scenario(raw)
        active = _active_joints(scenario.setup.exoskeleton.active_mask)
        self.limits.check_scenario(dict(body.scenario or {}), active)
        self.limits.check_controller(
            {k: v for k, v in body.controller.model_dump().items() if k != "kind"}, active
        )
        link = body.link_loss or LinkLossIn(
            policy=self.settings.link_loss_policy,
            timeout_s=self.settings.link_loss_timeout_s,
            ramp_s=self.settings.link_loss_ramp_s,
        )
        raw.pop("controller", None)
        return create_session(
            db,
            patient,
            controller_kind=scenario.controller_kind,
            controller_params=dict(scenario.controller_params),
            exoskeleton_configuration=body.exoskeleton,
            plant="sim" if self.settings.plant == "sim" else "can",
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

    # -- lifecycle --------------------------------------------------------------------------

    def start(self, session_id: int, principal: Principal) -> None:
        """Start a created session: it is ``starting`` when this returns (well within a
        second) and turns ``running`` by itself once its loop ticks; stop and the e-stop reach
        it all along (its loop reads the e-stop word from its first tick).

        Raises:
            ConflictError: the e-stop is latched, too many sessions run, or not ``created``.
            NotFoundError: no such session.
        """
        if self.estop_latched:
            raise ConflictError("the e-stop is latched: a therapist must reset it first")
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            if session.state != SessionState.CREATED.value:
                raise ConflictError(
                    f"session {session_id} is {session.state}: only a created session can start"
                )
            plan = plan_for(session, self.settings)
            link = LinkLossIn.model_validate(dict(session.scenario or {}).get("link_loss", {}))
        with self._lock:  # the e-stop takes this lock too: a start is either refused or reached
            if self.estop_latched:
                raise ConflictError("the e-stop is latched: a therapist must reset it first")
            if session_id in self._runtimes:
                raise ConflictError(f"session {session_id} is already starting")
            if len(self._runtimes) >= self.settings.max_running_sessions:
                raise ConflictError(
                    f"{len(self._runtimes)} sessions are running: at most "
                    f"{self.settings.max_running_sessions} may run at once"
                )
            runtime = SessionRuntime(
                session_id,
                plan,
                self.database,
                on_end=self._ended,
                on_run_state=self._loop_state,
                standby=self._take_standby(),
            )
            self._runtimes[session_id] = runtime
            self._links[session_id] = _LinkState(link)
        try:
            with self.database.transaction() as db:
                transition(db, session_id, SessionState.STARTING)
        except ExotutorError:
            self._forget(session_id)
            raise
        self._audit(principal, "start", session_id, {})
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
        if self.estop_latched:
            raise ConflictError("the e-stop is latched: a therapist must reset it first")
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
                    if current != target.value and current in (
                        SessionState.RUNNING.value,
                        SessionState.PAUSED.value,
                    ):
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
        reply = self._send(runtime, command)
        if not reply.ok:
            raise ConflictError(reply.message)
        with self.database.transaction() as db:
            if get_session(db, session_id).state != target.value:  # the pump may have followed
                transition(db, session_id, target)
        return reply.message

    def _ended(self, session_id: int, how: str, _reason: str) -> None:
        """A loop ended by itself (from the runtime's thread)."""
        runtime = self._forget(session_id)
        if runtime is None:
            return
        if how == "finished":
            duration = runtime.plan.duration_s
            self._end_in_store(
                session_id, SessionState.COMPLETED, f"planned duration of {duration:g} s reached"
            )
        else:
            self._end_in_store(
                session_id, SessionState.INTERRUPTED, "the loop process ended unexpectedly"
            )

    def _end_in_store(self, session_id: int, state: SessionState, reason: str) -> None:
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            if session.state in (
                SessionState.STARTING.value,
                SessionState.RUNNING.value,
                SessionState.PAUSED.value,
            ):
                transition(db, session_id, state, reason=reason)

    def _forget(self, session_id: int) -> SessionRuntime | None:
        with self._lock:
            self._links.pop(session_id, None)
            return self._runtimes.pop(session_id, None)

    def _require_runtime(self, session_id: int) -> SessionRuntime:
        runtime = self.runtime(session_id)
        if runtime is None:
            with self.database.transaction() as db:
                state = get_session(db, session_id).state  # NotFoundError for an unknown id
            raise ConflictError(f"session {session_id} is {state}: its loop is not running")
        return runtime

    @staticmethod
    def _send(runtime: SessionRuntime, command: Command) -> CommandReply:
        try:
            return runtime.command(command)
        except SessionRuntimeError as err:
            raise ConflictError(str(err)) from err

    # -- parameters -------------------------------------------------------------------------

    def set_weights(
        self, session_id: int, alpha: float, beta: float, principal: Principal
    ) -> dict[str, float]:
        """New α and β: the loop's controller first (at a tick boundary), then the record.

        Raises:
            ConfigError: out of the caller's bounds, or refused by the controller.
            ConflictError: the session has ended, or its controller has no weights.
        """
        check_weights_for_role(principal, alpha, beta)
        self._spend_change(session_id)
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            kind = session.controller_kind
            self._require_open(session)
        if not takes_weights(kind):
            raise ConflictError(
                f"session {session_id} runs controller {kind!r}, which has no cost weights "
                "(mpc and optimal have)"
            )
        t_s = self._apply_live(session_id, SetWeights(alpha, beta))
        with self.database.transaction() as db:
            user = db.get(User, principal.user_id)
            for name, value in (("alpha", alpha), ("beta", beta)):
                change_parameter(db, session_id, name, value, user=user, reason="weights", t_s=t_s)
        return {"alpha": alpha, "beta": beta}

    def set_controller(
        self, session_id: int, changes: dict[str, Any], principal: Principal
    ) -> tuple[str, dict[str, Any]]:
        """Researchers' live tuning: any ``[controller]`` key, ``kind`` included.

        Raises:
            ConfigError: a parameter the controller does not take or a value it refuses.
            ConflictError: the session has ended.
        """
        if not changes:
            raise ConfigError("controller: give at least one parameter to change")
        self._spend_change(session_id)
        changes = dict(changes)
        new_kind = changes.pop("kind", None)
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            self._require_open(session)
            kind = new_kind or session.controller_kind
            base = dict(session.controller_params) if kind == session.controller_kind else {}
            merged = effective_parameters(kind, {**base, **changes})  # validates, or raises
            modes = CONFIGURATIONS.get(session.exoskeleton_configuration)
            active = _active_joints([m is JointMode.ACTIVE for m in modes] if modes else [1, 1, 1])
        self.limits.check_controller(changes, active)
        # The loop keeps the stiffness in force across a rebuild of the same kind; a new
        # kind, or a new stiffness asked for, starts from the value given.
        if "stiffness_nm_per_rad" in merged and (
            new_kind is not None or "stiffness_nm_per_rad" in changes
        ):
            self._check_stiffness_step(session_id, merged["stiffness_nm_per_rad"])
        t_s = self._apply_live(
            session_id,
            SetControllerParams(changes if new_kind is None else merged, new_kind),
        )
        with self.database.transaction() as db:
            user = db.get(User, principal.user_id)
            session = get_session(db, session_id, lock=True)
            if new_kind is not None and new_kind != session.controller_kind:
                db.add(
                    ParameterChange(
                        session_id=session_id,
                        user_id=principal.user_id,
                        parameter="kind",
                        old_value=session.controller_kind,
                        new_value=new_kind,
                        reason="controller",
                        t_s=t_s,
                    )
                )
                session.controller_kind = new_kind
                session.controller_params = merged
            else:
                for name, value in changes.items():
                    change_parameter(
                        db, session_id, name, value, user=user, reason="controller", t_s=t_s
                    )
            db.flush()
            return session.controller_kind, dict(session.controller_params)

    def _spend_change(self, session_id: int) -> None:
        """One live change of this session's budget (REST and socket alike).

        Raises:
            RateLimitError: over ``live_changes_per_s`` (HTTP 429).
        """
        rate = self.settings.live_changes_per_s
        with self._lock:
            bucket = self._budgets.get(session_id)
            if bucket is None:
                bucket = self._budgets[session_id] = TokenBucket(rate, max(2.0 * rate, 1.0))
        bucket.take(f"live changes of session {session_id}")

    def _check_stiffness_step(self, session_id: int, new_k: Any) -> None:
        """Refuse a live stiffness increase above the per-change limit (a decrease is safe).

        Raises:
            ConfigError: naming ``stiffness_nm_per_rad``, the step and the limit.
        """
        runtime = self.runtime(session_id)
        frame = runtime.latest_frame() if runtime is not None else None
        if runtime is None or frame is None:
            return
        active = runtime.setup.exoskeleton.active_mask
        target = np.broadcast_to(np.asarray(new_k, dtype=float), (3,))
        step = np.where(active, target - frame.robot_stiffness_nm_per_rad, 0.0)
        limit = self.settings.stiffness_step_limit_nm_per_rad
        if float(np.max(step)) > limit:
            raise ConfigError(
                f"stiffness_nm_per_rad = {new_k}: a step of {float(np.max(step)):.1f} N m/rad "
                f"above the live stiffness; allowed step is 0-{limit:g} N m/rad per change "
                "(raise it in smaller steps)"
            )

    def _apply_live(self, session_id: int, command: Command) -> float | None:
        """Send a parameter change to the session's loop, if it runs; the loop time it acted."""
        runtime = self.runtime(session_id)
        if runtime is None:
            return None
        if not runtime.process.ready:
            raise ConflictError(
                f"session {session_id} is starting: change its settings once it runs"
            )
        reply = self._send(runtime, command)
        if not reply.ok:
            raise ConfigError(reply.message)
        tick = reply.status.tick if reply.status is not None else 0
        return tick * runtime.setup.dt_s

    @staticmethod
    def _require_open(session: TherapySession) -> None:
        if session.state in (
            s.value
            for s in (SessionState.COMPLETED, SessionState.ABORTED, SessionState.INTERRUPTED)
        ):
            raise ConflictError(f"session {session.id} is {session.state}: it can no longer change")

    # -- e-stop -----------------------------------------------------------------------------

    def estop(self, principal: Principal) -> dict[int, int]:
        """Latch the e-stop: every loop's e-stop word is set (zero torque from its next tick),
        then the latch is made durable. No database, no waiting on a loop.

        Returns:
            Per session, the generation of its e-stop word to watch for (:meth:`estop_ticks`).
        """
        with self._lock:  # a start in progress is either refused or already registered
            generations = {
                rt.session_id: rt.safety_block.set_estop(True) for rt in self._runtimes.values()
            }
            self.latch.mark(True, principal.username)
        self.audit.submit(
            principal.username, "estop", "all sessions", {"sessions": sorted(generations)}
        )
        return generations

    async def persist_latch(self, wait_s: float | None = None) -> bool:
        """Make the latch durable (fsync) on a thread of its own: neither the event loop nor
        the web server's thread pool waits on the disk.

        Args:
            wait_s: wait at most this long (None: until done). A busy disk can take seconds
                to fsync; the e-stop acted already (shared memory), so its reply waits a
                bounded time and says whether the latch was on disk by then (the write
                goes on; a shutdown waits for it).

        Returns:
            Whether the latch is on disk.
        """
        write = asyncio.get_running_loop().run_in_executor(self._latch_writer, self.latch.persist)
        if wait_s is None:
            await write
            return True
        try:
            await asyncio.wait_for(asyncio.shield(write), wait_s)
        except TimeoutError:
            return False
        return True

    async def estop_ticks(
        self, generations: dict[int, int], timeout_s: float = 0.05
    ) -> dict[str, int | str]:
        """Per session, the tick from which its torque is zero, or ``"starting"`` for a loop
        that has not ticked yet (its first tick reads the latched word)."""
        deadline = time.monotonic() + timeout_s
        out: dict[str, int | str] = {}
        pending = dict(generations)
        while True:
            for session_id, generation in list(pending.items()):
                runtime = self.runtime(session_id)
                tick = runtime.safety_block.acknowledged_tick(generation) if runtime else None
                if tick is not None or runtime is None:
                    out[str(session_id)] = tick if tick is not None else "ended"
                    del pending[session_id]
            if not pending or time.monotonic() >= deadline:
                break
            await asyncio.sleep(0.001)
        for session_id in pending:
            out[str(session_id)] = "starting"
        return out

    def estop_reset(self, principal: Principal) -> list[int]:
        """Clear the e-stop latch only (a therapist, after checking the patients): every
        session stays paused at zero torque until someone presses its Resume (a ramp from
        zero); a session's own safety stops stay."""
        with self._lock:
            self.latch.mark(False, principal.username)
            runtimes = list(self._runtimes.values())
            for runtime in runtimes:
                runtime.safety_block.set_estop(False)
        ids = sorted(r.session_id for r in runtimes)
        self.audit.submit(principal.username, "estop_reset", "all sessions", {"sessions": ids})
        return ids

    def safety_reset(self, session_id: int, reason: str, principal: Principal) -> str:
        """Clear one session's own safety stops (range of motion, velocity, drive fault …),
        never the e-stop, which only :meth:`estop_reset` clears.

        Raises:
            ConflictError: the session's loop is not running, or it refused.
        """
        runtime = self._require_runtime(session_id)
        reply = self._send(runtime, ResetSafety())
        if not reply.ok:
            raise ConflictError(reply.message)
        self.audit.submit(
            principal.username,
            "safety_reset",
            f"session {session_id}",
            {"reason": reason, "result": reply.message},
        )
        return reply.message

    def _audit(
        self, principal: Principal, action: str, session_id: int | None, details: dict[str, Any]
    ) -> None:
        with self.database.transaction() as db:
            db.add(
                AuditRecord(
                    actor=principal.username,
                    action=action,
                    subject="all sessions" if session_id is None else f"session {session_id}",
                    details=details,
                )
            )

    # -- link loss --------------------------------------------------------------------------

    def connect(self, session_id: int, principal: Principal, device: str = "") -> int:
        """A controlling client opened a socket on a session; its id for :meth:`seen`.

        A screen that reconnects (a page reload) with the ``device`` of a screen that a
        hand-over had made an observer stays an observer."""
        now = time.monotonic()
        with self._lock:
            client_id = next(self._client_ids)
            client = _Client(session_id, principal.username, now, device)
            others = [c for c in self._clients.values() if c.session_id == session_id]
            if device and any(not c.controlling and c.device == device for c in others):
                client.controlling = False
            self._clients[client_id] = client
            link = self._links.get(session_id)
            if link is not None:
                link.armed = True
                link.last_seen = now
        return client_id

    def controlling(self, client_id: int) -> bool:
        with self._lock:
            client = self._clients.get(client_id)
            return client is not None and client.controlling

    def demoted_by(self, client_id: int) -> str:
        """Who took control from this client ("" while it controls)."""
        with self._lock:
            client = self._clients.get(client_id)
            return "" if client is None or client.controlling else client.demoted_by

    def take_control(self, client_id: int, principal: Principal) -> list[str]:
        """Make this client the session's only controlling one; the screens it took over."""
        with self._lock:
            me = self._clients.get(client_id)
            if me is None:
                raise ConflictError("this socket is not connected to a session")
            me.controlling, me.demoted_by = True, ""
            others = []
            for cid, c in self._clients.items():
                if cid != client_id and c.session_id == me.session_id and c.controlling:
                    c.controlling, c.demoted_by = False, principal.username
                    others.append(f"{c.username} ({c.device or 'no device id'})")
            session_id = me.session_id
        self.audit.submit(
            principal.username, "take_control", f"session {session_id}", {"from": others}
        )
        return others

    def controllers(self, session_id: int) -> list[dict[str, str]]:
        """The screens that control a session now (user name and device id)."""
        with self._lock:
            return [
                {"username": c.username, "device": c.device}
                for c in self._clients.values()
                if c.session_id == session_id and c.controlling
            ]

    def seen(self, client_id: int) -> None:
        """The client sent something: it is there."""
        now = time.monotonic()
        with self._lock:
            client = self._clients.get(client_id)
            if client is None:
                return
            client.last_seen = now
            link = self._links.get(client.session_id)
            if link is not None and client.controlling:
                link.last_seen = now

    def disconnect(self, client_id: int) -> None:
        with self._lock:
            self._clients.pop(client_id, None)

    def _watch(self) -> None:
        while not self._stop.wait(WATCHDOG_PERIOD_S):
            try:
                self._check_links()
            except Exception:
                LOG.exception("link-loss watchdog failed")

    def _check_links(self) -> None:
        now = time.monotonic()
        actions: list[tuple[int, str]] = []
        with self._lock:
            for session_id, link in self._links.items():
                if not link.armed:
                    continue
                timeout = link.policy.timeout_s
                present = any(
                    c.session_id == session_id and c.controlling and now - c.last_seen <= timeout
                    for c in self._clients.values()
                )
                if not present and not link.lost and now - link.last_seen > timeout:
                    link.lost = True
                    actions.append((session_id, "lost"))
                elif present and link.lost:
                    link.lost = False
                    actions.append((session_id, "restored"))
        for session_id, what in actions:
            self._on_link(session_id, what)

    def _on_link(self, session_id: int, what: str) -> None:
        runtime = self.runtime(session_id)
        link = self._links.get(session_id)
        if runtime is None or link is None:
            return
        policy, ramp_s, timeout_s = link.policy.policy, link.policy.ramp_s, link.policy.timeout_s
        if what == "lost":
            message = f"link lost: no controlling client for {timeout_s:g} s; policy {policy}"
            if policy == "ramp":
                message += f": robot stiffness to transparent over {ramp_s:g} s"
            runtime.log_event("link_loss", message)
            if policy == "ramp":
                self._send(runtime, SetAssistance(0.0, ramp_s))
            elif policy == "stop":  # seconds of work: not in the watchdog's own thread
                system = Principal(0, "link-loss watchdog", "admin")

                def stop() -> None:
                    try:
                        self.stop(session_id, system, reason=message, state=SessionState.ABORTED)
                    except ExotutorError as err:  # it ended meanwhile
                        LOG.info("link-loss stop of session %s: %s", session_id, err)

                threading.Thread(target=stop, name=f"link-loss-{session_id}", daemon=True).start()
        else:
            runtime.log_event("link_restored", f"link restored; policy {policy}")
            if policy == "ramp":
                self._send(runtime, SetAssistance(1.0, ramp_s))

    # -- shutdown ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop every loop (zero torque) and mark its session interrupted."""
        self._stop.set()
        with self._lock:
            standby, self._standby = self._standby, None
        if standby is not None:
            standby.close()
        self.audit.close()
        self._latch_writer.shutdown(wait=True)
        for session_id in self.running_ids():
            runtime = self._forget(session_id)
            if runtime is None:
                continue
            runtime.end()
            self._end_in_store(
                session_id, SessionState.INTERRUPTED, "the server shut down while it ran"
            )
