"""One clinical name per controller kind, for every screen and page a clinician reads.

The API, scenarios and the store keep the kinds (``"mpc"``, ``"optimal"`` …); the help text,
the Progress view, the end-of-session summary, both reports and the dashboard's labels say
:data:`CLINICAL_NAMES` instead, so no screen calls one controller two things. The browser gets
the table with the server's vocabulary (``controller_names``); nothing keeps a copy.
"""

from __future__ import annotations

CLINICAL_NAMES: dict[str, str] = {
    "mpc": "assist-as-needed (MPC)",
    "optimal": "assist-as-needed (per step)",
    "fixed": "fixed support",
    "transparent": "no support",
    "oscillator": "hip oscillator",
}
"""A controller kind → its one clinical name (every kind of
:data:`controller.control.base.CONTROLLER_KINDS`)."""


def clinical_name(kind: str) -> str:
    """The clinical name of ``kind``; the kind itself for one the table does not know (a
    plug-in controller), so a page never shows an empty label."""
    return CLINICAL_NAMES.get(kind, kind)
