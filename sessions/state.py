"""The life of a session:
``created → starting → running ⇄ paused → completed | aborted | interrupted``.

``starting`` is the loop process warming up: the e-stop, stop and the store already see the
session, and it turns ``running`` by itself when its loop ticks.

``interrupted`` is never chosen by a person: it is what the store writes when it finds a
session left ``running`` or ``paused`` by a process that died (see
:func:`sessions.repository.mark_interrupted`). A session may be aborted before it starts
(the patient did not come); every other change is refused.
"""

from __future__ import annotations

from enum import StrEnum

from sessions.errors import IllegalTransitionError, StoreConfigError


class SessionState(StrEnum):
    CREATED = "created"
    STARTING = "starting"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"


_ENDS = frozenset({SessionState.COMPLETED, SessionState.ABORTED, SessionState.INTERRUPTED})

TRANSITIONS: dict[SessionState, frozenset[SessionState]] = {
    SessionState.CREATED: frozenset(
        {SessionState.STARTING, SessionState.RUNNING, SessionState.ABORTED}
    ),
    SessionState.STARTING: frozenset({SessionState.RUNNING}) | _ENDS,
    SessionState.RUNNING: frozenset({SessionState.PAUSED}) | _ENDS,
    SessionState.PAUSED: frozenset({SessionState.RUNNING}) | _ENDS,
    SessionState.COMPLETED: frozenset(),
    SessionState.ABORTED: frozenset(),
    SessionState.INTERRUPTED: frozenset(),
}
"""Allowed next states of each state."""

ACTIVE_STATES = frozenset({SessionState.STARTING, SessionState.RUNNING, SessionState.PAUSED})
"""States in which a process owns the session (and must keep its heartbeat)."""

TERMINAL_STATES = _ENDS


def parse_state(value: str) -> SessionState:
    """The state named ``value``.

    Raises:
        StoreConfigError: an unknown name (the message lists the allowed ones).
    """
    try:
        return SessionState(value)
    except ValueError as err:
        allowed = ", ".join(s.value for s in SessionState)
        raise StoreConfigError(f"session.state = {value!r}: allowed values are {allowed}") from err


def check_transition(old: SessionState | str, new: SessionState | str) -> SessionState:
    """Validate ``old → new`` and return ``new`` as a :class:`SessionState`.

    Raises:
        StoreConfigError: a state name that does not exist.
        IllegalTransitionError: the state machine does not allow the change.
    """
    old_s, new_s = parse_state(str(old)), parse_state(str(new))
    if new_s not in TRANSITIONS[old_s]:
        allowed = ", ".join(sorted(s.value for s in TRANSITIONS[old_s])) or "none (final state)"
        raise IllegalTransitionError(
            f"session state {old_s.value} → {new_s.value} is not allowed; "
            f"from {old_s.value} the allowed next states are: {allowed}"
        )
    return new_s
