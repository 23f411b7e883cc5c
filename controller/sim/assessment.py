"""The assessment walk: a few simulated steps at low assistance, so the patient's own
impedance carries the leg, and the patient's stiffness and damping estimated from what the
encoders and the drive measured (``exotutor suggest``, before
:func:`controller.control.suggest.suggest_from_estimates`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.control.base import FixedImpedance
from controller.errors import ConfigError
from controller.estimation.impedance_ls import estimate_step_impedance
from controller.sim.simulator import Simulator
from controller.system.setup import SimulationSetup
from controller.types import StepRecord

Vector = NDArray[np.float64]

ASSESSMENT_STEPS = 8
ASSESSMENT_STIFFNESS_NM_PER_RAD = 10.0
ASSESSMENT_DAMPING_NMS_PER_RAD = 1.0
"""The walk's settings: low assistance, so the patient's own impedance carries the leg."""


class _Recorder(FixedImpedance):
    """Fixed low impedance that keeps every finished step (the assessment walk)."""

    def __init__(self, stiffness: float, damping: float) -> None:
        super().__init__(stiffness, damping)
        self.records: list[StepRecord] = []

    def end_step(self, record: StepRecord) -> None:
        self.records.append(record)


def assess(
    setup: SimulationSetup,
    steps: int = ASSESSMENT_STEPS,
    estimator: str = "augmented",
) -> tuple[Vector, Vector, int]:
    """Walk ``steps`` steps at low assistance and estimate the patient's impedance per joint
    and sub-phase (mean over the steps after the first); returns (K, B, steps used).

    Raises:
        ConfigError: ``steps`` outside 2-200.
    """
    if not (2 <= steps <= 200):
        raise ConfigError(f"suggest.steps = {steps}: allowed range is 2-200")
    walker = _Recorder(ASSESSMENT_STIFFNESS_NM_PER_RAD, ASSESSMENT_DAMPING_NMS_PER_RAD)
    sim = Simulator(setup, walker)
    sim.run(steps)
    fits = [
        estimate_step_impedance(r, sim.leg.model, setup.exoskeleton, estimator=estimator)
        for r in walker.records[1:]
    ]
    k = np.nanmean([f.stiffness_nm_per_rad for f in fits], axis=0)
    b = np.nanmean([f.damping_nms_per_rad for f in fits], axis=0)
    return k, b, len(fits)
