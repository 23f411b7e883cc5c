"""The loop's command protocol: what a parent may ask of a running loop, and its replies.

Importable without the loop (no numpy kernels, no plant): the server sends these over the
loop process's pipe and reads :class:`LoopStatus` back.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class RunState(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    FINISHED = "finished"  # the planned ticks are done; the plant is stopped
    STOPPED = "stopped"


RUN_STATES: tuple[RunState, ...] = tuple(RunState)


@dataclass(frozen=True, slots=True)
class Command:
    """Base of what the command channel carries (all validated in the loop process)."""

    @property
    def name(self) -> str:
        return type(self).__name__.lower()


@dataclass(frozen=True, slots=True)
class Start(Command):
    """Bring the plant up and start ticking."""


@dataclass(frozen=True, slots=True)
class Pause(Command):
    """Keep ticking at zero torque (the controller is not called)."""


@dataclass(frozen=True, slots=True)
class Resume(Command):
    """Assist again after a pause."""


@dataclass(frozen=True, slots=True)
class Stop(Command):
    """Zero torque, stop the plant, end the session (the loop process exits)."""


@dataclass(frozen=True, slots=True)
class EStop(Command):
    """Zero torque at the next tick, latched until :class:`ResetSafety`."""


@dataclass(frozen=True, slots=True)
class ResetSafety(Command):
    """Clear the e-stop and trips (and a drive fault) after the cause is gone."""


@dataclass(frozen=True, slots=True)
class SetWeights(Command):
    """The cost weights alpha (tracking) and beta (torque) of an optimising controller."""

    alpha: float
    beta: float


@dataclass(frozen=True, slots=True)
class SetControllerParams(Command):
    """New controller parameters (merged with those in force), or a new controller kind."""

    params: Mapping[str, Any] = field(default_factory=dict)
    kind: str | None = None


@dataclass(frozen=True, slots=True)
class SetAssistance(Command):
    """Scale the controller's torque (and reported stiffness) to ``scale`` over ``ramp_s``.

    The link-loss policy ramps a session down to transparent (scale 0) when its controlling
    clients are gone, and back up to 1 when one returns; the ramp is linear, tick by tick, so
    the robot never changes its help in a jump.
    """

    scale: float
    ramp_s: float = 0.0


@dataclass(frozen=True, slots=True)
class GetStatus(Command):
    """Only the reply's status (with up-to-date lateness percentiles)."""


@dataclass(frozen=True, slots=True)
class LoopStatus:
    """The latest state of a loop (also kept in the state channel's shared block)."""

    run_state: str
    safety_state: str
    tick: int
    step: int
    misses: int
    skipped: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    controller: str
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    assistance_scale: float = 1.0


@dataclass(frozen=True, slots=True)
class CommandReply:
    """The loop's answer to a command: applied or refused, and why."""

    ok: bool
    message: str
    status: LoopStatus | None = None
