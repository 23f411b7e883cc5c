"""The server's own refusal: a well-formed request the session's state does not allow.

It sits below every module that raises it (the session manager, the e-stop, the live
changes, the routes), so none of them imports another only for its error; the application
maps it to HTTP 409 (:data:`backend.app.STATUS_OF`).
"""

from __future__ import annotations

from controller.errors import ExotutorError


class ConflictError(ExotutorError):
    """The request is well-formed but the session's state does not allow it (HTTP 409)."""
