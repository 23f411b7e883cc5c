"""Where the loop is in the gait: the phase stage protocol and the simulator's swing schedule."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from controller.errors import ConfigError
from controller.model.gait import ReferenceSample
from controller.system.setup import SimulationSetup
from controller.types import JointState


@dataclass(frozen=True, slots=True)
class PhaseSample:
    """Where in the gait the leg is at one tick."""

    step: int
    tick: int  # tick within the step
    reference: ReferenceSample
    last_tick: bool  # the step ends after this tick


class PhaseStage(Protocol):
    """Gives the gait phase (and so the reference) for each tick."""

    ticks_per_step: int

    def reset(self) -> None: ...

    def update(self, tick: int, state: JointState | None, dt_s: float) -> PhaseSample: ...


class SwingSchedule:
    """The default phase stage: swing phases back to back at the reference's own timing.

    It is the simulator's schedule (toe-off to heel strike in ``ticks_per_step`` ticks,
    then the next step), so a loop on a :class:`~controller.runtime.plant.SimPlant` or on the drive
    emulator is in phase with the simulated leg. A phase estimator (the oscillator issue)
    replaces it for walking on real hardware.
    """

    def __init__(self, references: list[ReferenceSample]) -> None:
        if len(references) < 2:
            raise ConfigError("phase schedule: a step needs at least 2 ticks")
        self.references = references
        self.ticks_per_step = len(references)

    @classmethod
    def from_setup(cls, setup: SimulationSetup) -> SwingSchedule:
        """The swing phase of ``setup``'s gait at its control rate, as the simulated leg runs it."""
        return cls(setup.reference_grid().references)

    def reset(self) -> None:
        """Nothing to forget: the schedule is a function of the tick index."""

    def update(self, tick: int, state: JointState | None, dt_s: float) -> PhaseSample:
        step, k = divmod(tick, self.ticks_per_step)
        return PhaseSample(step, k, self.references[k], k == self.ticks_per_step - 1)
