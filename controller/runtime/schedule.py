"""Where the loop is in the gait: the phase stage protocol and the simulated leg's schedules.

Two schedules, chosen by the set-up's ``schedule`` (the scenario key):

* :class:`GaitSchedule` (``"gait"``, the product's default): each gait cycle is the swing
  (toe-off to heel strike) and then the stance (heel strike to the next toe-off), on the
  stride time of the session's speed, so a step takes on the loop's clock what it takes on
  a treadmill. The controller acts in swing; in stance the loop applies its stance policy;
* :class:`SwingSchedule` (``"swing"``): swing phases back to back, the seed's simulations
  (every seed table) and ``simulate_through_loop``'s comparisons with the simulator.

A step of the controller (``begin_step``/``end_step``, the step record) is the swing phase
in both: what seed 002 assists, estimates and optimises.
"""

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
    last_tick: bool  # the step's swing ends after this tick (heel strike)
    stance: bool = False  # a stance tick: after the step's swing, before the next toe-off


class PhaseStage(Protocol):
    """Gives the gait phase (and so the reference) for each tick.

    ``ticks_per_step``: ticks of a swing phase (the controller's step); ``ticks_per_cycle``:
    ticks from one toe-off to the next as this stage walks them (stance included or not).
    """

    ticks_per_step: int
    ticks_per_cycle: int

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
        self.ticks_per_cycle = self.ticks_per_step

    @classmethod
    def from_setup(cls, setup: SimulationSetup) -> SwingSchedule:
        """The swing phase of ``setup``'s gait at its control rate, as the simulated leg runs it."""
        return cls(setup.reference_grid().references)

    def reset(self) -> None:
        """Nothing to forget: the schedule is a function of the tick index."""

    def update(self, tick: int, state: JointState | None, dt_s: float) -> PhaseSample:
        step, k = divmod(tick, self.ticks_per_step)
        return PhaseSample(step, k, self.references[k], k == self.ticks_per_step - 1)


class GaitSchedule:
    """The whole gait cycle: each step's swing, then its stance, on the stride time.

    Cycle ``s`` starts at toe-off: ticks ``0 .. n_swing - 1`` are the swing of step ``s``
    (the simulated leg's, tick for tick), ticks ``n_swing ..`` its stance, whose
    :class:`PhaseSample` has ``stance = True``, the cycle's tick in ``tick`` and a stance
    reference (sub-phase 0). A cycle lasts ``n_swing + n_stance`` ticks, the stride time to
    within a tick.
    """

    def __init__(self, swing: list[ReferenceSample], stance: list[ReferenceSample]) -> None:
        if len(swing) < 2 or len(stance) < 1:
            raise ConfigError("phase schedule: a swing needs 2 ticks, a stance 1")
        self.references = swing
        self.stance_references = stance
        self.ticks_per_step = len(swing)
        self.ticks_per_cycle = len(swing) + len(stance)

    @classmethod
    def from_setup(cls, setup: SimulationSetup) -> GaitSchedule:
        """``setup``'s swing and stance at its control rate, as the simulated leg walks them."""
        return cls(setup.reference_grid().references, setup.stance_references())

    def reset(self) -> None:
        """Nothing to forget: the schedule is a function of the tick index."""

    def update(self, tick: int, state: JointState | None, dt_s: float) -> PhaseSample:
        step, k = divmod(tick, self.ticks_per_cycle)
        n = self.ticks_per_step
        if k < n:
            return PhaseSample(step, k, self.references[k], k == n - 1)
        return PhaseSample(step, k, self.stance_references[k - n], False, True)


def make_schedule(setup: SimulationSetup) -> SwingSchedule | GaitSchedule:
    """The phase stage of ``setup.schedule`` (``gait`` or ``swing``)."""
    if setup.schedule == "gait":
        return GaitSchedule.from_setup(setup)
    return SwingSchedule.from_setup(setup)
