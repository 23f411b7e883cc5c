"""What the dashboard needs to say things as the server does: the safety vocabulary, the
session states and the limits its messages quote.

The browser gets :func:`browser_vocabulary` with ``/api/presets`` (which it loads first), so
its badge order, its stop sentences, its live and ended states, the stiffness that is 100 %
assistance and the re-arm ramp's duration come from the modules that define them
(:mod:`controller.runtime.alarms`, :mod:`sessions.state`, :mod:`controller.control.names`, the optimising controllers'
default, :data:`controller.runtime.loop.REARM_RAMP_S`) instead of copies in JavaScript.
"""

from __future__ import annotations

from typing import Any

from controller.control.names import CLINICAL_NAMES
from controller.runtime.alarms import vocabulary
from controller.runtime.loop import REARM_RAMP_S
from sessions.outcomes import default_stiffness_ceiling
from sessions.state import ACTIVE_STATES, TERMINAL_STATES, SessionState


def browser_vocabulary() -> dict[str, Any]:
    """The safety vocabulary, the session states (``session_states`` in the state
    machine's order; ``live_states``: a loop runs; ``terminal_states``: ended) and the clinical
    name of each controller kind (``controller_names``, :mod:`controller.control.names`)."""
    order = list(SessionState)
    return {
        **vocabulary(),
        "session_states": [s.value for s in order],
        "live_states": [s.value for s in order if s in ACTIVE_STATES],
        "terminal_states": [s.value for s in order if s in TERMINAL_STATES],
        "controller_names": dict(CLINICAL_NAMES),
    }


def browser_limits() -> dict[str, float]:
    """The numbers the dashboard's figures and messages quote: the stiffness that counts as
    100 % assistance where a controller has no ceiling of its own (N m/rad), and how long
    assistance ramps back in at a Resume (s)."""
    return {
        "stiffness_ceiling_nm_per_rad": default_stiffness_ceiling(),
        "rearm_ramp_s": REARM_RAMP_S,
    }
