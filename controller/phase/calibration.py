"""What the reference gait data say about the hip's phase portrait (the estimators' calibration).

The phase-portrait estimator (:mod:`controller.phase.estimation`) reads the portrait angle

    ψ = atan2(−θ' / ω̂, θ − θ_c)             (eq. 4 of seed 000, sign chosen so ψ grows)

and needs to know which gait phase each ψ is: the portrait angle of the reference hip curve
at heel strike (the phase offset) and, more generally, the reference's whole map ψ → gait %
(hip curves are not sinusoids: the map is monotone but not linear). The adaptive frequency
oscillator (:mod:`controller.phase.afo`) needs the reference's harmonic amplitudes (its priors) and
the phase of its fundamental at 0 %. Both come from here, built from the packaged reference
subjects' hip curves (:func:`controller.model.gait.reference_hip_curve`; by default their population
mean, :data:`POPULATION`), never from a trial being analysed.

:meth:`PhaseCalibration.reversed` gives the calibration of the same walk played backwards
(phase ``1 − p``), which is what lets the offline analysis (:mod:`controller.phase.tracking`)
run the unchanged estimators backwards in time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError, DataError
from controller.model.gait import HIP_CURVE_DATASETS, reference_hip_curve
from controller.phase.events import TWO_PI
from controller.phase.front_end import FrontEnd, front_end_lag_s

POPULATION: tuple[str, ...] = HIP_CURVE_DATASETS
"""The default calibration: every packaged reference subject, averaged. No one subject stands
for a patient whose own curve is unknown: Falisse's hip reaches each portrait angle of
mid-stance about 5 % of the cycle later than the other two, and on leave-one-subject-out
runs (synthetic walks of one reference curve, calibrated on the others) the mean of two
subjects has a heel-strike bias between those of either alone, never the worse one."""

PRIOR_STRIDE_TIME_S = 1.1
"""Stride-time prior for a calibration whose subjects give none, s (Falisse's 1.11 s)."""

WALK_HARMONICS = 8
"""Fourier terms of a walker's own curve: as the gait module's fit of the packaged references
(within 1° of their mean); on synthetic walks 6 and 8 did alike, 4 under-fits and 10 over-fits
recordings of 1.3 strides."""


def _monotone_turn(psi: NDArray[np.float64]) -> NDArray[np.float64]:
    """One turn of ψ made non-decreasing: flat where the curve hesitates or loops back, and
    never past ``ψ[0] + 2π`` (which closes the turn at 100 %)."""
    out = np.minimum(np.maximum.accumulate(psi), psi[0] + TWO_PI)
    out[-1] = psi[0] + TWO_PI
    return out


@dataclass(frozen=True, slots=True, eq=False)
class PhaseCalibration:
    """What the reference gait data say about the hip's phase portrait.

    Attributes:
        dataset: the normative dataset it was built from (``"…-reversed"`` played backwards).
        stride_time_s: the dataset's stride time, s (the prior cadence).
        center_deg: midrange of the reference hip curve, clinical degrees.
        half_range_deg: half its peak-to-peak range, degrees.
        psi_rad: portrait angle at ``phase``, non-decreasing, from the offset to offset + 2π.
        phase: gait phase, fraction of the cycle, ``[0, 1]``.
        harmonics_deg: amplitudes of the first harmonics of the hip curve, degrees.
        harmonic_phase_rad: their phases at 0 %: ``θ ≈ mean + Σ R_k sin(2π k p + ψ_k)``.
        mean_deg: mean of the hip curve, degrees.
        curve_deg: the reference hip curve on ``phase`` (degrees), for re-calibration.
        slope_deg: its derivative in phase on ``phase``, degrees per cycle.
        lag_s: the front-end lag folded into ``psi_rad`` at the reference cadence, s (0 for
            the exact portrait).
    """

    dataset: str
    stride_time_s: float
    center_deg: float
    half_range_deg: float
    psi_rad: NDArray[np.float64]
    phase: NDArray[np.float64]
    harmonics_deg: NDArray[np.float64]
    harmonic_phase_rad: NDArray[np.float64]
    mean_deg: float
    curve_deg: NDArray[np.float64]
    slope_deg: NDArray[np.float64]
    lag_s: float = 0.0

    @property
    def offset_rad(self) -> float:
        """Portrait angle of the reference hip at 0 % (heel strike): the phase offset."""
        return float(self.psi_rad[0])

    @property
    def fundamental_offset_rad(self) -> float:
        """Phase of the reference hip's first harmonic at 0 % (the AFO's offset)."""
        return float(self.harmonic_phase_rad[0])

    def phase_of(self, psi_rad: float) -> float:
        """Gait phase in [0, 1) at portrait angle ``psi_rad`` (any turn)."""
        rel = (psi_rad - self.offset_rad) % TWO_PI + self.offset_rad
        p = float(np.interp(rel, self.psi_rad, self.phase))
        return 0.0 if p >= 1.0 else p

    def confidence(self, phase: float) -> float:
        """How well the portrait angle pins the phase down here, 0-1.

        ``(dψ/dp / 2π)²`` clipped at 1: where the hip hesitates (flexion plateau around heel
        strike) ψ hardly moves over many percent of the cycle and a small error in ψ is a
        large error in phase; the estimator then trusts its own clock instead.
        """
        i = min(int(phase * (self.phase.size - 1)), self.phase.size - 2)
        slope = (self.psi_rad[i + 1] - self.psi_rad[i]) / (self.phase[i + 1] - self.phase[i])
        return min(1.0, (slope / TWO_PI) ** 2)

    @classmethod
    def from_reference(
        cls,
        datasets: str | Sequence[str] = POPULATION,
        samples: int = 1000,
        harmonics: int = 3,
    ) -> PhaseCalibration:
        """Calibrate from packaged reference subjects (Fourier-smoothed by the gait module).

        With several subjects (the default: all of them, :data:`POPULATION`) the hip curves
        are averaged in phase and the stride times, where known, in time: a population mean
        subject, since the estimator must serve users whose own curve is unknown. One
        dataset calibrates to that subject alone.

        Raises:
            ConfigError: unknown dataset, or ``samples`` below 100.
            DataError: the reference portrait does not turn once around its centre.
        """
        if samples < 100:
            raise ConfigError(f"samples = {samples}: allowed range is >= 100")
        names = (datasets,) if isinstance(datasets, str) else tuple(datasets)
        if not names:
            raise ConfigError(f"datasets: name at least one of {', '.join(HIP_CURVE_DATASETS)}")
        curves = [reference_hip_curve(name, samples) for name in names]
        periods = [c.stride_time_s for c in curves if c.stride_time_s is not None]
        return cls._from_curve(
            "+".join(names),
            np.mean([c.hip_deg for c in curves], axis=0),
            np.mean([c.slope_deg for c in curves], axis=0),
            float(np.mean(periods)) if periods else PRIOR_STRIDE_TIME_S,
            harmonics,
        )

    @classmethod
    def _from_curve(
        cls,
        dataset: str,
        hip_deg: NDArray[np.float64],
        slope_deg: NDArray[np.float64],
        stride_time_s: float,
        harmonics: int,
    ) -> PhaseCalibration:
        """The calibration of one hip curve and its phase derivative on a closed phase grid.

        Raises:
            DataError: the portrait does not turn once around its centre.
        """
        phase = np.arange(hip_deg.size) / (hip_deg.size - 1)
        center = 0.5 * (hip_deg.max() + hip_deg.min())
        omega = TWO_PI / stride_time_s
        psi = np.unwrap(np.arctan2(-slope_deg / stride_time_s / omega, hip_deg - center))
        if not abs(psi[-1] - psi[0] - TWO_PI) < 1e-6:
            raise DataError(f"{dataset}: the hip portrait does not turn once per stride")
        k = np.arange(1, harmonics + 1)
        basis = TWO_PI * np.outer(phase[:-1], k)
        a = 2.0 * np.mean(hip_deg[:-1, None] * np.cos(basis), axis=0)
        b = 2.0 * np.mean(hip_deg[:-1, None] * np.sin(basis), axis=0)
        return cls(
            dataset=dataset,
            stride_time_s=stride_time_s,
            center_deg=float(center),
            half_range_deg=float(0.5 * (hip_deg.max() - hip_deg.min())),
            psi_rad=_monotone_turn(psi),
            phase=phase,
            harmonics_deg=np.hypot(a, b),
            harmonic_phase_rad=np.arctan2(a, b),
            mean_deg=float(np.mean(hip_deg[:-1])),
            curve_deg=hip_deg,
            slope_deg=slope_deg,
        )

    @classmethod
    def from_walk(
        cls,
        phase: NDArray[np.float64],
        hip_deg: NDArray[np.float64],
        stride_time_s: float,
        name: str = "walk",
        harmonics: int = WALK_HARMONICS,
        samples: int = 1000,
    ) -> PhaseCalibration:
        """Calibrate to one walker's own hip curve, from samples whose phase is estimated.

        A Fourier series of ``harmonics`` terms is fitted by least squares to the hip angle
        against the estimated phase (all strides of a recording together), then calibrated
        as a reference curve is. Its 0 % is wherever the estimate put it: this keeps the
        estimator's timing and gives it the walker's shape, so that the flexion plateau at
        heel strike is crossed along the walker's curve in either direction of time.

        Args:
            phase: gait phase of each sample, fraction [0, 1).
            hip_deg: hip flexion of each sample, degrees.
            stride_time_s: the walker's stride time, s.
            name: what to call it (``dataset``).
            harmonics: terms of the fit, 1-12.
            samples: points of the phase grid, >= 100.

        Raises:
            ConfigError: ``harmonics`` or ``samples`` out of range.
            DataError: a phase gap of more than a tenth of the cycle with no sample, fewer
                samples than twice the fit's terms, or a curve whose portrait does not turn
                once around its centre.
        """
        if not 1 <= harmonics <= 12:
            raise ConfigError(f"harmonics = {harmonics}: allowed range is 1-12")
        if samples < 100:
            raise ConfigError(f"samples = {samples}: allowed range is >= 100")
        p = np.asarray(phase, dtype=float) % 1.0
        y = np.asarray(hip_deg, dtype=float)
        covered = np.sort(p)
        gaps = np.diff(np.r_[covered, covered[0] + 1.0])
        if y.size < 2 * (2 * harmonics + 1) or gaps.max() > 0.1:
            raise DataError(f"{name}: the samples do not cover every tenth of the cycle")
        k = np.arange(1, harmonics + 1)
        basis = TWO_PI * np.outer(p, k)
        design = np.hstack([np.ones((p.size, 1)), np.cos(basis), np.sin(basis)])
        coef = np.linalg.lstsq(design, y, rcond=None)[0]
        a, b = coef[1 : harmonics + 1], coef[harmonics + 1 :]
        grid = TWO_PI * np.outer(np.arange(samples + 1) / samples, k)
        curve = coef[0] + np.cos(grid) @ a + np.sin(grid) @ b
        slope = TWO_PI * (np.cos(grid) @ (k * b) - np.sin(grid) @ (k * a))
        return cls._from_curve(name, curve, slope, float(stride_time_s), harmonics)

    def reversed(self) -> PhaseCalibration:
        """The exact calibration of the same walk played backwards in time.

        Backwards, the hip curve is ``θ(1 − p)`` and its slope ``−θ'(1 − p)``: the portrait
        turns the other way (ψ → −ψ) and the reversed walk's phase is ``1 − p``, with its
        "heel strike" (the wrap of ``1 − p``) at the same instants. The unchanged estimators
        run on a reversed recording with this calibration.
        """
        name = self.dataset.removesuffix("-reversed")
        if name == self.dataset:
            name = f"{self.dataset}-reversed"
        return self._from_curve(
            name,
            self.curve_deg[::-1].copy(),
            -self.slope_deg[::-1],
            self.stride_time_s,
            self.harmonics_deg.size,
        )

    def through_front_end(
        self, dt_s: float, cutoff_hz: float, offsets: int = 8
    ) -> PhaseCalibration:
        """The same map, seen through the estimator's filter at sampling interval ``dt_s``.

        The reference cycle is sampled at ``dt_s`` (``offsets`` staggered starts fill the
        phase grid), passed through :class:`~controller.phase.front_end.FrontEnd`, and the
        steady-state portrait angle is tabulated against the *true* phase of the sample. Lag
        and the attenuation of the curve's sharp corners are then in the table, at the
        reference cadence.

        Raises:
            DataError: the filtered portrait does not turn once per stride.
        """
        period = self.stride_time_s
        cycles = 4
        n = int(cycles * period / dt_s)
        omega = TWO_PI / period
        all_p, all_psi = [], []
        for j in range(offsets):
            t = (np.arange(n) + j / offsets) * dt_s
            p = (t / period) % 1.0
            y = np.interp(p, self.phase, self.curve_deg, period=1.0)
            front = FrontEnd(dt_s, cutoff_hz)
            out = np.array([front.update(float(v)) for v in y])
            last = t >= (cycles - 1) * period
            theta, rate = out[last, 0], out[last, 1]
            center = 0.5 * (theta.max() + theta.min())
            all_p.append(p[last])
            all_psi.append(np.arctan2(-rate / omega, theta - center))
        order = np.argsort(np.concatenate(all_p))
        p_sorted = np.concatenate(all_p)[order]
        psi_sorted = np.unwrap(np.concatenate(all_psi)[order])
        if not abs(psi_sorted[-1] - psi_sorted[0] - TWO_PI) < 0.5:
            raise DataError(f"{self.dataset}: the filtered hip portrait does not turn once")
        p_ext = np.concatenate([p_sorted[-1:] - 1.0, p_sorted, p_sorted[:1] + 1.0])
        psi_ext = np.concatenate([psi_sorted[-1:] - TWO_PI, psi_sorted, psi_sorted[:1] + TWO_PI])
        psi = _monotone_turn(np.interp(self.phase, p_ext, psi_ext))
        return replace(
            self,
            psi_rad=psi,
            center_deg=float(center),
            lag_s=front_end_lag_s(dt_s, cutoff_hz),
        )
