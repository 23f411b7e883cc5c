"""Who is at the screen: the controlling clients of each session, hand-over, and link loss.

Promise: a session that has had a controlling client, and whose every controlling client has
been silent or gone for longer than its ``timeout_s``, has its link-loss policy run once
(and once more when a client is back); a session driven only by REST calls (scripts) never
arms it.

Control: each dashboard socket opened with ``control=true`` (the default) is a controlling
client; it names its screen with ``device=…`` (kept across a page reload). A socket opened
with ``control=false`` observes: it sees everything and may press the e-stop, but changes
nothing, and is not a client here. Hand-over is explicit: :meth:`Presence.take_control`
makes that client the session's only controlling one, and the others become observers (a
screen that reconnects with the device id of a demoted one stays an observer).

Link loss: each controlling client must send a message (a heartbeat will do) at least every
``timeout_s``. The policy is logged in the session's safety record: ``hold`` keeps the
assistance as it is, ``ramp`` scales the robot's torque and stiffness down to zero
(transparent) over ``ramp_s`` and back up over ``ramp_s`` when a client returns, ``stop``
ends the session (aborted).

Time comes from an injected clock, and :meth:`Presence.check` is called from outside (the
session manager's watchdog thread, or a test with its own ``now``): this object has no
thread of its own.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

from backend.errors import ConflictError
from backend.estop import AuditWriter
from backend.schemas import LinkLossIn
from backend.security import Principal


class LinkLossActions(Protocol):
    """What a link-loss policy does to a session's loop (nothing once the loop has ended)."""

    def log_event(self, session_id: int, kind: str, message: str) -> None:
        """Write an entry in the session's safety record."""

    def set_assistance(self, session_id: int, scale: float, ramp_s: float) -> None:
        """Scale the robot's assistance to ``scale`` (0 transparent, 1 full) over ``ramp_s``."""

    def abort(self, session_id: int, reason: str) -> None:
        """End the session as aborted (seconds of work: not on the caller's thread)."""


@dataclass
class _Client:
    session_id: int
    username: str
    last_seen: float
    device: str = ""
    controlling: bool = True
    demoted_by: str = ""


@dataclass
class _Link:
    policy: LinkLossIn
    last_seen: float
    armed: bool = False
    lost: bool = False


class Presence:
    """The controlling clients of every live session and their link-loss watch.

    Args:
        actions: what the policies do to a loop.
        audit: where hand-overs are recorded.
        clock: monotonic seconds (tests inject their own).
    """

    def __init__(
        self,
        actions: LinkLossActions,
        audit: AuditWriter,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.actions = actions
        self.audit = audit
        self.clock = clock
        self._clients: dict[int, _Client] = {}
        self._links: dict[int, _Link] = {}
        self._client_ids = itertools.count(1)
        self._lock = threading.Lock()

    # -- sessions ---------------------------------------------------------------------------

    def watch(self, session_id: int, policy: LinkLossIn) -> None:
        """A session's loop starts: watch its link (armed by its first controlling client)."""
        with self._lock:
            self._links[session_id] = _Link(policy, self.clock())

    def forget(self, session_id: int) -> None:
        """The session's loop ended: no policy runs for it any more."""
        with self._lock:
            self._links.pop(session_id, None)

    def link_loss(self, session_id: int) -> Literal["ok", "lost"] | None:
        """The link's state, or None for a session not watched."""
        with self._lock:
            link = self._links.get(session_id)
            return None if link is None else ("lost" if link.lost else "ok")

    # -- clients ----------------------------------------------------------------------------

    def connect(self, session_id: int, principal: Principal, device: str = "") -> int:
        """A controlling client opened a socket on a session; its id for :meth:`seen`."""
        now = self.clock()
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
        """Make this client the session's only controlling one; the screens it took over.

        Raises:
            ConflictError: the client is not connected.
        """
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
        now = self.clock()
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

    # -- the watch --------------------------------------------------------------------------

    def check(self, now: float) -> list[tuple[int, Literal["lost", "restored"]]]:
        """Run the policy of each link lost or restored by ``now`` (clock seconds).

        Returns:
            The changes found, in the order their policies ran.
        """
        changes: list[tuple[int, Literal["lost", "restored"], LinkLossIn]] = []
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
                    changes.append((session_id, "lost", link.policy))
                elif present and link.lost:
                    link.lost = False
                    changes.append((session_id, "restored", link.policy))
        for session_id, what, policy in changes:
            self._respond(session_id, what, policy)
        return [(session_id, what) for session_id, what, _ in changes]

    def _respond(self, session_id: int, what: str, link: LinkLossIn) -> None:
        policy, ramp_s, timeout_s = link.policy, link.ramp_s, link.timeout_s
        if what == "lost":
            message = f"link lost: no controlling client for {timeout_s:g} s; policy {policy}"
            if policy == "ramp":
                message += f": robot stiffness to transparent over {ramp_s:g} s"
            self.actions.log_event(session_id, "link_loss", message)
            if policy == "ramp":
                self.actions.set_assistance(session_id, 0.0, ramp_s)
            elif policy == "stop":
                self.actions.abort(session_id, message)
        else:
            self.actions.log_event(session_id, "link_restored", f"link restored; policy {policy}")
            if policy == "ramp":
                self.actions.set_assistance(session_id, 1.0, ramp_s)
