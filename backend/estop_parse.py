"""The REST e-stop sent from the HTTP parser: a press leaves as its headers are read.

Under a flood of other requests (logins, live changes, downloads) the server's event loop
has a queue of ready work, and a request's ASGI task starts only after that queue: a press
handled by :class:`backend.estop.EStopFirst` waits for it. This parser subclass sends the
press from inside ``data_received``, the callback that reads the request's bytes, before
the request's task is even created; the route then finishes it as before (acknowledgements,
durable latch, reply). It relies on uvicorn's httptools protocol, which ``uvicorn[standard]``
installs; without httptools the middleware alone sends the press.
"""

from __future__ import annotations

from typing import Any

from backend.estop import is_press, send_early

try:
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
except ImportError:  # pragma: no cover - uvicorn[standard] brings httptools
    HttpToolsProtocol = None  # type: ignore[assignment,misc]


def estop_first_protocol(state: Any) -> type | None:
    """The HTTP protocol class for uvicorn's ``http=`` that sends presses for ``state``'s
    manager as their headers are parsed; None where httptools is missing."""
    if HttpToolsProtocol is None:
        return None

    class EStopFirstProtocol(HttpToolsProtocol):
        """httptools' protocol, with the press sent as the request's headers are complete."""

        def on_headers_complete(self) -> None:
            super().on_headers_complete()
            scope = self.scope
            if is_press(scope):
                send_early(state, scope)

    return EStopFirstProtocol
