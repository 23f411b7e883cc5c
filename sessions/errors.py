"""The errors ``sessions`` raises on purpose: one base, subclasses that match builtins."""

from __future__ import annotations

from controller.errors import ConfigError, ExotutorError


class SessionStoreError(ExotutorError):
    """Base of every error of the session store."""


class NotFoundError(SessionStoreError, LookupError):
    """A session, patient or user that does not exist (the message names which)."""


class IllegalTransitionError(SessionStoreError, ValueError):
    """A session state change the state machine does not allow (names both states)."""


class SessionClosedError(SessionStoreError, ValueError):
    """A change to a session that has ended (completed, aborted, interrupted)."""


class ConfirmationError(SessionStoreError, PermissionError):
    """A destructive operation was not confirmed the way it must be."""


class RecorderError(SessionStoreError, RuntimeError):
    """The recorder could not store what it was given (the cause is chained)."""


class StoreConfigError(ConfigError):
    """A database setting or stored value is outside what the store accepts."""


__all__ = [
    "ConfirmationError",
    "IllegalTransitionError",
    "NotFoundError",
    "RecorderError",
    "SessionClosedError",
    "SessionStoreError",
    "StoreConfigError",
]
