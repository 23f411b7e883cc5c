"""Changes to a session's controller while it may run: who may, how often, how far, in what order.

Promise: a change reaches the store only after the session's loop took it (where a loop
runs), so the store never says something the loop refused. Before that, in order: the
caller's role (weights outside a therapist's bounds, keys only a researcher may set), the
session's change budget (``live_changes_per_s``, REST and socket alike: HTTP 429 beyond),
the session still open, the installation limits, and a stiffness increase no larger than
``stiffness_step_limit_nm_per_rad`` above what the loop has in force (a decrease is safe).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.errors import ConflictError
from backend.limits import InstallationLimits
from backend.plans import check_weights_for_role, takes_weights
from backend.runtime import SessionRuntime, SessionRuntimeError
from backend.security import Principal
from backend.settings import Settings
from backend.throttle import TokenBucket
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import CONFIGURATIONS, JointMode
from controller.runtime.commands import Command, CommandReply, SetControllerParams, SetWeights
from sessions.db import Database
from sessions.models import ParameterChange, TherapySession, User
from sessions.repository import change_parameter, effective_parameters, get_session
from sessions.state import TERMINAL_STATES


def active_joints(mask: Any) -> dict[str, bool]:
    """Per joint name, whether the exoskeleton drives it (the installation limits' view)."""
    return dict(zip(JOINTS, (bool(a) for a in mask), strict=True))


def command_loop(runtime: SessionRuntime, command: Command) -> CommandReply:
    """The loop's reply to ``command``; a loop that is gone or did not answer is a conflict
    with the session's state (HTTP 409), not a server error.

    Raises:
        ConflictError: the loop did not take the command.
    """
    try:
        return runtime.command(command)
    except SessionRuntimeError as err:
        raise ConflictError(str(err)) from err


def require_open(session: TherapySession) -> None:
    """Raises ConflictError for a session that has ended."""
    if session.state in TERMINAL_STATES:
        raise ConflictError(f"session {session.id} is {session.state}: it can no longer change")


class LiveChanges:
    """The live-change policy of one server.

    Args:
        settings: the change budget and the stiffness step limit.
        database: the sessions and their parameter records.
        limits: the installation's limits.
        runtime: the running loop of a session id, or None where none runs.
        limits_of: the limits of a session's device (default: ``limits`` for every one).
    """

    def __init__(
        self,
        settings: Settings,
        database: Database,
        limits: InstallationLimits,
        runtime: Callable[[int], SessionRuntime | None],
        limits_of: Callable[[TherapySession], InstallationLimits] | None = None,
    ) -> None:
        self.settings = settings
        self.database = database
        self.limits = limits
        self.limits_of = limits_of
        self.runtime = runtime
        self._budgets: dict[int, TokenBucket] = {}
        self._lock = threading.Lock()

    def set_weights(
        self, session_id: int, alpha: float, beta: float, principal: Principal
    ) -> dict[str, float]:
        """New α and β: the loop's controller first (at a tick boundary), then the record.

        Raises:
            ConfigError: out of the caller's bounds, or refused by the controller.
            ConflictError: the session has ended, or its controller has no weights.
            RateLimitError: over the session's change budget.
        """
        check_weights_for_role(principal, alpha, beta)
        self._spend_change(session_id)
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            kind = session.controller_kind
            require_open(session)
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
            RateLimitError: over the session's change budget.
        """
        if not changes:
            raise ConfigError("controller: give at least one parameter to change")
        self._spend_change(session_id)
        changes = dict(changes)
        new_kind = changes.pop("kind", None)
        with self.database.transaction() as db:
            session = get_session(db, session_id)
            require_open(session)
            kind = new_kind or session.controller_kind
            base = dict(session.controller_params) if kind == session.controller_kind else {}
            merged = effective_parameters(kind, {**base, **changes})  # validates, or raises
            modes = CONFIGURATIONS.get(session.exoskeleton_configuration)
            active = active_joints([m is JointMode.ACTIVE for m in modes] if modes else [1, 1, 1])
            limits = self.limits if self.limits_of is None else self.limits_of(session)
        limits.check_controller(changes, active)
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

    def stiffness_reachable(self, session_id: int, wanted: Any) -> NDArray[np.float64] | None:
        """``wanted`` (per joint) lowered to what one live change may raise the stiffness to
        now: the last swing's stiffness plus the step limit, less a tenth of it for an adaptive
        controller's own moves before the change arrives; None: the loop is not running."""
        runtime = self.runtime(session_id)
        frame = runtime.latest_frame() if runtime is not None else None
        if runtime is None or frame is None:
            return None
        if frame.subphase == 0:  # stance
            frame = runtime.process.channel.latest_swing_frame() or frame
        step = 0.9 * self.settings.stiffness_step_limit_nm_per_rad
        ceiling = frame.robot_stiffness_nm_per_rad + step
        target = np.broadcast_to(np.asarray(wanted, dtype=float), (3,))
        return np.minimum(target, np.floor(10.0 * ceiling) / 10.0)

    def _check_stiffness_step(self, session_id: int, new_k: Any) -> None:
        """Refuse a live stiffness increase above the per-change limit (a decrease is safe).

        The step is taken from the stiffness the loop applied in its latest swing: in stance
        the robot is transparent (zero), and the next toe-off goes on from the last swing.

        Raises:
            ConfigError: naming ``stiffness_nm_per_rad``, the step and the limit.
        """
        runtime = self.runtime(session_id)
        frame = runtime.latest_frame() if runtime is not None else None
        if runtime is None or frame is None:
            return
        if frame.subphase == 0:  # stance
            frame = runtime.process.channel.latest_swing_frame() or frame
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
        reply = command_loop(runtime, command)
        if not reply.ok:
            raise ConfigError(reply.message)
        tick = reply.status.tick if reply.status is not None else 0
        return tick * runtime.setup.dt_s
