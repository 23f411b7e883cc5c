"""Who may start: one live session per patient and per device that moves a leg.

A session is *live* from the moment its start is admitted (``starting``) until its loop is
forgotten (stopped, finished, died): ``starting``, ``running`` and ``paused`` all hold their
claims. Two loops commanding the same drives, or one patient walking in two sessions at
once, is exactly what must never happen, so the claims are taken under one lock, together
with the session's own admission (:meth:`backend.manager.SessionManager.start`), before any
store write: two concurrent starts cannot both pass.

A device whose plant is ``sim`` moves nothing (the plant is a simulation inside the loop
process), so several sessions may share it up to ``max_running_sessions``; ``can`` and
``can-emulator`` devices (the emulator stands in for the drives and is held to the same
rule) admit one live session at a time.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from backend.errors import ConflictError

SHARED_PLANTS = frozenset({"sim"})
"""Plants whose device several live sessions may share (nothing physical is commanded)."""


@dataclass(frozen=True)
class Claim:
    """What one live session holds: its patient and its device."""

    session_id: int
    patient_id: int
    device: str
    plant: str


class Admission:
    """The live sessions' claims on patients and devices (thread-safe)."""

    def __init__(self) -> None:
        self._claims: dict[int, Claim] = {}
        self._lock = threading.Lock()

    def claim(self, claim: Claim) -> None:
        """Admit ``claim`` or refuse it, naming who holds the patient or the device.

        Raises:
            ConflictError: the patient is in another live session, or the device (one that
                moves drives) runs another session.
        """
        with self._lock:
            for held in self._claims.values():
                if held.session_id == claim.session_id:
                    raise ConflictError(f"session {claim.session_id} is already starting")
                if held.patient_id == claim.patient_id:
                    raise ConflictError(
                        f"patient {claim.patient_id} is already in session {held.session_id}, "
                        f"which is live on device {held.device!r}: stop it first"
                    )
                if held.device == claim.device and claim.plant not in SHARED_PLANTS:
                    raise ConflictError(
                        f"device {claim.device!r} is busy: session {held.session_id} is live "
                        "on it (one session per device): stop it first"
                    )
            self._claims[claim.session_id] = claim

    def release(self, session_id: int) -> None:
        """The session is no longer live (idempotent)."""
        with self._lock:
            self._claims.pop(session_id, None)

    def sessions_on(self, device: str) -> list[int]:
        """The live sessions on ``device`` (at most one, except on a shared one)."""
        with self._lock:
            return sorted(c.session_id for c in self._claims.values() if c.device == device)

    def holder(self, device: str) -> int | None:
        """The live session on ``device`` (the newest, on a shared one), or None."""
        return max(self.sessions_on(device), default=None)
