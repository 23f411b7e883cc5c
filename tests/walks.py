"""Synthetic walks from the packaged reference hip curves, for the gait-phase tests.

A walk is a reference subject's hip curve laid stride after stride, each stride ±3 % around a
stride time, with 0.2° of encoder noise: what a walker with exactly that subject's hip would
record. Built from :func:`controller.model.gait.reference_hip_curve` only (never from a holdout trial).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.model.gait import reference_hip_curve


@dataclass(frozen=True)
class Walk:
    """t (s, 0 at the first sample), hip (deg), true phase per sample, true heel strikes (s;
    every stride start after the first sample, the one ending the walk included)."""

    t_s: NDArray[np.float64]
    hip_deg: NDArray[np.float64]
    phase: NDArray[np.float64]
    heel_strikes_s: NDArray[np.float64]


def hip_walk(
    dataset: str,
    stride_s: float,
    strides: int = 8,
    dt_s: float = 0.01,
    seed: int = 0,
    offset_deg: float = 0.0,
    start: float = 0.3,
) -> Walk:
    """``strides`` strides of ``dataset``'s hip curve, starting at phase ``start``."""
    rng = np.random.default_rng(seed)
    curve = reference_hip_curve(dataset)
    periods = stride_s * (1.0 + 0.03 * rng.uniform(-1.0, 1.0, strides))
    strikes = np.concatenate([[0.0], np.cumsum(periods)])
    t = np.arange(start * periods[0], strikes[-1], dt_s)
    k = np.searchsorted(strikes, t, side="right") - 1
    phase = (t - strikes[k]) / periods[k]
    hip = np.interp(phase, curve.phase, curve.hip_deg) + offset_deg
    hip = hip + rng.normal(0.0, 0.2, t.size)
    return Walk(t - t[0], hip, phase, strikes[1:] - t[0])
