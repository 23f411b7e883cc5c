"""The safety vocabulary: states, event kinds, their priorities and their words, once.

The supervisor (:mod:`controller.runtime.safety`) emits these kinds, the loop's state channel
stores their indices, the 3D view colours and labels the states, the clinical report and the
dashboard (which gets :func:`vocabulary` from ``/api/presets``) say the same words for each, so
an event reads the same on the screen, in the PDF and in the therapist guide.

Words are the clinician's, with clinical units: a joint speed in °/s (the supervisor measures
rad/s), a range of motion in degrees. Each kind has

* ``words``: a short phrase for a list or a table whose joint is a column of its own;
* ``sentence``: one line naming the joint, the value and the limit, a template whose
  placeholders are ``{at}`` (`` at the knee`` or nothing), ``{value}`` and ``{limit}`` (the
  event's numbers times ``scale``, shown with ``digits`` significant digits) and
  ``{message}`` (the supervisor's own text), filled by :func:`str.format` in Python and by
  the dashboard's ``fillSentence`` in the browser.
"""

from __future__ import annotations

import math
from typing import Any

SAFETY_STATES: tuple[str, ...] = ("ok", "warning", "stopped", "estop")
"""The supervisor's states, least to most severe (the loop's state channel stores the index)."""
SAFETY_STATE_LABELS: dict[str, str] = {
    "ok": "OK",
    "warning": "WARNING",
    "stopped": "STOPPED",
    "estop": "E-STOP",
}
"""Each state as a label in capitals (the 3D view's, the dashboard's state line)."""

STOP_KINDS: tuple[str, ...] = (
    "drive_fault",
    "connection_lost",
    "stale_measurement",
    "non_finite",
    "velocity_limit",
    "rom_stop",
    "controller_error",
    "estop",
)
LIMIT_KINDS: tuple[str, ...] = (
    "rom_warning",
    "rom_fade",
    "stiffness_limit",
    "torque_limit",
    "torque_rate_limit",
)
CLEAR_KINDS: tuple[str, ...] = ("rom_warning_cleared",)
"""The end of a condition that has hysteresis (so a display can take its notice down)."""
EVENT_KINDS: tuple[str, ...] = (*STOP_KINDS, *LIMIT_KINDS, "reset", *CLEAR_KINDS)
"""Every kind the supervisor emits, in a fixed order (the loop's state channel stores the
index; new kinds go at the end)."""
SESSION_EVENT_KINDS: tuple[str, ...] = (
    "paused",
    "resumed",
    "link_loss",
    "link_restored",
    "telemetry_dropped",
    "loop_died",
    "store_fault_pause",
)
"""Kinds the server writes into a session's event record beside the supervisor's
(``loop_died``: the loop process ended without being asked; the loop cannot say it)."""
ROBOT_STOP_KINDS: tuple[str, ...] = (*STOP_KINDS, "loop_died")
"""Every kind after which the robot gives no torque: the supervisor's stops, and the loop's
death (no control program runs the joints; on CAN the drives switch themselves off)."""

ALARM_PRIORITIES: tuple[str, ...] = ("high", "medium", "low", "info")
"""IEC 60601-1-8's alarm priorities, most urgent first, and information signals."""
EVENT_PRIORITY: dict[str, str] = {
    **dict.fromkeys(STOP_KINDS, "high"),  # zero torque: someone must act now
    "rom_fade": "medium",  # the robot is withdrawing help: look soon
    "stiffness_limit": "medium",
    "torque_limit": "medium",
    "rom_warning": "low",  # be aware: nothing the robot does has changed
    "torque_rate_limit": "low",
    "reset": "info",
    **dict.fromkeys(CLEAR_KINDS, "info"),
    "loop_died": "high",  # the server's: no control program runs the joints any more
}
"""The priority of each event kind (a function of the kind alone, so every reader of the
state channel derives the same one); of the server's own kinds only ``loop_died`` has one."""

EVENT_WORDS: dict[str, str] = {
    "rom_warning": "joint near the end of its allowed range",
    "rom_fade": "help faded near the end of the allowed range",
    "rom_stop": "stopped: joint beyond its allowed range",
    "stiffness_limit": "robot stiffness capped",
    "torque_limit": "robot torque capped",
    "torque_rate_limit": "robot torque change slowed",
    "velocity_limit": "stopped: joint speed over its limit",
    "drive_fault": "stopped: drive fault",
    "connection_lost": "stopped: drive connection lost",
    "stale_measurement": "stopped: sensor reading late",
    "non_finite": "stopped: invalid sensor reading",
    "controller_error": "stopped: controller error",
    "estop": "emergency stop",
    "reset": "safety stop reset",
    "link_loss": "dashboard link lost",
    "link_restored": "dashboard link restored",
    "paused": "paused by the therapist",
    "resumed": "resumed: help ramped back in",
    "telemetry_dropped": "recording gap: frames not stored",
    "rom_warning_cleared": "joint back inside its range",
    "loop_died": "stopped: the control program ended unexpectedly",
    "store_fault_pause": "paused: the database is unavailable",
}
"""Each kind (the supervisor's and the server's) in plain words."""

_STOP_SENTENCES: dict[str, str] = {
    "estop": "E-STOP pressed",
    "rom_stop": (
        "range of motion{at}: {value}°, at its mechanical limit "
        "(the allowed range ends at {limit}°)"
    ),
    "velocity_limit": "joint speed{at}: {value}°/s (limit {limit}°/s)",
    "stale_measurement": "no sensor reading for {value} ms (limit {limit} ms)",
    "non_finite": "invalid sensor reading{at}",
    "drive_fault": "drive fault: {message}",
    "connection_lost": "connection to the drive lost",
    "controller_error": "the controller failed",
    "loop_died": "the control program of this session stopped unexpectedly ({message})",
}
EVENT_SENTENCES: dict[str, str] = {
    **{kind: f"{words}{{at}}" for kind, words in EVENT_WORDS.items()},
    **_STOP_SENTENCES,
}
"""Each kind as one line (module docstring): a stop says what stopped the session, with the
joint, the value and the limit in clinical units; other kinds are their words at the joint."""

EVENT_ACTIONS: dict[str, str] = {
    "loop_died": ("The joints are unpowered: support the patient's leg, then start a new session."),
}
"""What to do now, for a kind a person must act on at once and whose screen cannot say it
otherwise (the dashboard's banner after a loop's death: the session's screen is gone)."""

LINK_LOSS_BADGE: dict[str, str] = {
    "held": "control screen lost — assistance unchanged",
    "fading": "control screen lost — assistance fading",
    "off": "control screen lost — no assistance",
}
"""What a screen's safety badge says while no controlling screen answers (the link-loss policy
runs): ``held`` while assistance is whole (the ``hold`` policy, or a ramp not begun),
``fading`` while it ramps down, ``off`` once it is zero. A badge reading "ok" at 0 %
assistance would tell the observer nothing is wrong."""

EVENT_SCALE: dict[str, float] = {"velocity_limit": math.degrees(1.0)}
"""What an event's value and limit are multiplied by for its sentence (rad/s to °/s); 1 for
kinds not listed."""
EVENT_DIGITS: dict[str, int] = {"stale_measurement": 3}
"""Significant digits of a sentence's numbers; 3 for kinds not listed."""


def event_sentence(
    kind: str,
    joint: str | None,
    value: float | None,
    limit: float | None,
    message: str,
    number: Any,
) -> str:
    """The line :data:`EVENT_SENTENCES` gives an event (its message, else its kind, for a kind
    it does not know).

    Args:
        kind: the event's kind.
        joint: the joint, or None/``""`` when the event is not about one.
        value: the event's value, in the supervisor's unit (None: none).
        limit: the limit it was checked against, same unit (None: none).
        message: the supervisor's text (a drive fault's sentence quotes it).
        number: ``number(value, digits) -> str``, the caller's number formatter (so a
            missing value reads as it does everywhere else on the caller's page).
    """
    template = EVENT_SENTENCES.get(kind)
    if template is None:
        return message or kind
    scale = EVENT_SCALE.get(kind, 1.0)
    digits = EVENT_DIGITS.get(kind, 3)
    return template.format(
        at=f" at the {joint}" if joint else "",
        value=number(None if value is None else value * scale, digits),
        limit=number(None if limit is None else limit * scale, digits),
        message=message or "see the event list",
    )


def vocabulary() -> dict[str, Any]:
    """The vocabulary as JSON for the dashboard: states in order of severity with their labels,
    and per kind its priority (None for the server's own kinds but ``loop_died``), words,
    sentence, what to do (``action``, None for most), scale and digits."""
    return {
        "safety_states": list(SAFETY_STATES),
        "safety_state_labels": dict(SAFETY_STATE_LABELS),
        "stop_kinds": list(STOP_KINDS),
        "link_loss_badge": dict(LINK_LOSS_BADGE),
        "events": {
            kind: {
                "priority": EVENT_PRIORITY.get(kind),
                "words": EVENT_WORDS[kind],
                "sentence": EVENT_SENTENCES[kind],
                "action": EVENT_ACTIONS.get(kind),
                "scale": EVENT_SCALE.get(kind, 1.0),
                "digits": EVENT_DIGITS.get(kind, 3),
            }
            for kind in (*EVENT_KINDS, *SESSION_EVENT_KINDS)
        },
    }
