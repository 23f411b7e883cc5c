"""Mean ± SD profiles over the gait cycle, their summary values, and differences between two
conditions (seed 002 §3.3, Figs. 10-13).

A profile is the mean and the stride-to-stride standard deviation (sample SD, ``ddof=1``,
as MATLAB's ``std``) at each of the 101 points of the cycle, over every stride kept in a
condition. Its summary values are read from the mean curve: peak and its timing (% of the
cycle), minimum, range of motion (peak − minimum), and the stride-to-stride variability
(the SD averaged over the cycle), which is what the seed compares between walking with and
without the exoskeleton.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.analysis.strides import CYCLE_PCT, CYCLE_POINTS
from controller.errors import DataError


@dataclass(frozen=True, slots=True, eq=False)
class Profile:
    """One variable in one condition over the gait cycle.

    Attributes:
        mean: mean over the strides at each point of :data:`CYCLE_PCT` (the variable's unit:
            degrees, or normalised EMG).
        sd: stride-to-stride sample SD at each point (NaN with a single stride).
        strides: strides averaged.
    """

    mean: NDArray[np.float64]
    sd: NDArray[np.float64]
    strides: int

    def __post_init__(self) -> None:
        if self.mean.shape != (CYCLE_POINTS,) or self.sd.shape != (CYCLE_POINTS,):
            raise DataError(f"a profile has {CYCLE_POINTS} points of mean and SD")
        if self.strides < 1:
            raise DataError("a profile needs at least one stride")

    @classmethod
    def of(cls, cycles: ArrayLike) -> Profile:
        """The profile of strides resampled to the cycle, shape (strides, 101).

        Raises:
            DataError: no strides, or not 101 points each.
        """
        c = np.asarray(cycles, dtype=float)
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] != CYCLE_POINTS:
            raise DataError(f"profiles need at least one stride of {CYCLE_POINTS} points")
        sd = c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.full(CYCLE_POINTS, math.nan)
        return cls(c.mean(axis=0), sd, c.shape[0])

    @property
    def peak(self) -> float:
        """Largest value of the mean curve."""
        return float(np.max(self.mean))

    @property
    def peak_pct(self) -> float:
        """Where in the cycle the mean curve peaks, %."""
        return float(CYCLE_PCT[int(np.argmax(self.mean))])

    @property
    def minimum(self) -> float:
        """Smallest value of the mean curve."""
        return float(np.min(self.mean))

    @property
    def minimum_pct(self) -> float:
        """Where in the cycle the mean curve is lowest, %."""
        return float(CYCLE_PCT[int(np.argmin(self.mean))])

    @property
    def rom(self) -> float:
        """Range of motion (or of activation) of the mean curve: peak − minimum."""
        return self.peak - self.minimum

    @property
    def variability(self) -> float:
        """Stride-to-stride SD averaged over the cycle (NaN with a single stride)."""
        return float(np.mean(self.sd))


@dataclass(frozen=True, slots=True, eq=False)
class Difference:
    """Condition B minus condition A for one variable.

    Attributes:
        diff: mean of B − mean of A at each point of the cycle.
        pooled_sd: stride-to-stride SD of both conditions pooled at each point,
            ``sqrt(((nA − 1) sdA² + (nB − 1) sdB²) / (nA + nB − 2))`` (NaN with one stride
            in each).
        a, b: the two profiles.
    """

    diff: NDArray[np.float64]
    pooled_sd: NDArray[np.float64]
    a: Profile
    b: Profile

    @classmethod
    def between(cls, a: Profile, b: Profile) -> Difference:
        """B − A, with the stride-to-stride variability of both."""
        dof = a.strides + b.strides - 2
        if dof > 0:
            var_a = np.nan_to_num(a.sd**2) * (a.strides - 1)
            var_b = np.nan_to_num(b.sd**2) * (b.strides - 1)
            pooled = np.sqrt((var_a + var_b) / dof)
        else:
            pooled = np.full(CYCLE_POINTS, math.nan)
        return cls(b.mean - a.mean, pooled, a, b)

    @property
    def rms(self) -> float:
        """Root mean square of the difference over the cycle."""
        return float(np.sqrt(np.mean(self.diff**2)))

    @property
    def largest(self) -> float:
        """The difference of largest magnitude (signed)."""
        return float(self.diff[int(np.argmax(np.abs(self.diff)))])

    @property
    def largest_pct(self) -> float:
        """Where in the cycle the difference is largest, %."""
        return float(CYCLE_PCT[int(np.argmax(np.abs(self.diff)))])

    @property
    def variability_ratio(self) -> float:
        """Stride-to-stride variability of B over that of A (the seed: larger with the
        exoskeleton); NaN when either has a single stride."""
        return self.b.variability / self.a.variability if self.a.variability > 0 else math.nan
