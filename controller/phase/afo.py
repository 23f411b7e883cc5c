"""The baseline gait-phase estimator: an adaptive frequency oscillator (AFO).

Righetti et al. 2006 in the multi-oscillator form of Ronsse et al. 2011: a pool of oscillators
at ω, 2ω, 3ω whose phases, frequency and amplitudes are *learnt* from the error between the
hip angle and their sum. Its fundamental phase is mapped to gait % with the reference hip's
fundamental phase at 0 % (:class:`~controller.phase.calibration.PhaseCalibration`), the same
calibration data as the phase-portrait estimator it is compared with. Causal, like the live
estimator; :func:`controller.phase.tracking.track_phase` also runs it offline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.integrators import rk4_step
from controller.phase.calibration import PhaseCalibration
from controller.phase.events import (
    STRIDE_TIME_BOUNDS_S,
    TWO_PI,
    HeelStrikeDetector,
    PhaseEstimate,
    check_ranges,
    check_sample,
)


@dataclass(frozen=True, slots=True, eq=False)
class AfoState:
    """The AFO's whole state, to warm-start another pass over the same walk.

    Attributes:
        phases_rad: phase of each oscillator, rad.
        omega_rad_s: the learnt fundamental frequency, rad/s (> 0).
        amplitudes_deg: amplitude of each oscillator, degrees.
        offset_deg: the learnt mean angle, degrees.

    Raises:
        ConfigError: arrays of different lengths, non-finite values or ω ≤ 0.
    """

    phases_rad: NDArray[np.float64]
    omega_rad_s: float
    amplitudes_deg: NDArray[np.float64]
    offset_deg: float

    def __post_init__(self) -> None:
        if self.phases_rad.shape != self.amplitudes_deg.shape or self.phases_rad.ndim != 1:
            raise ConfigError("afo_state: phases_rad and amplitudes_deg need one value each")
        values = np.r_[self.phases_rad, self.amplitudes_deg, self.offset_deg, self.omega_rad_s]
        if not (np.all(np.isfinite(values)) and self.omega_rad_s > 0.0):
            raise ConfigError("afo_state: values must be finite and omega_rad_s > 0")

    @property
    def stride_time_s(self) -> float:
        """2π/ω, s."""
        return TWO_PI / self.omega_rad_s

    def reversed(self) -> AfoState:
        """The same state for the walk played backwards from here.

        ``sin φ = sin(π − φ)``: with phases ``π − φ_i`` the sum is unchanged and each phase
        grows again at ``i ω`` as reversed time runs; frequency and amplitudes are the same.
        """
        return AfoState(
            (math.pi - self.phases_rad) % TWO_PI,
            self.omega_rad_s,
            self.amplitudes_deg.copy(),
            self.offset_deg,
        )


class AdaptiveFrequencyOscillator:
    """Baseline: a pool of adaptive oscillators (Righetti 2006; Ronsse et al. 2011, eq. 1–4).

    ``θ̂ = α0 + Σ_i α_i sin φ_i``, ``F = θ − θ̂``, and with ``S = Σ α_i``::

        φ_i' = i ω + ν_φ (F / S) cos φ_i       ω' = ν_ω (F / S) cos φ_1
        α_i' = η F sin φ_i                      α_0' = η F

    integrated by RK4 with the angle interpolated linearly between samples. Priors, as for the
    portrait estimator, from the reference: ω = 2π / T_ref, α_i its harmonic amplitudes,
    α_0 the first sample; the phases start at 0 (the AFO must find them). The default gains
    were chosen on synthetic walks built from the two packaged reference datasets (never on
    recorded trials): a frequency gain below the phase gain keeps ω from running away while
    the phase locks.

    Args:
        dt_s: sampling interval, s.
        calibration: the reference (priors and the 0 % offset of the fundamental).
        oscillators: number of harmonics, 1-6.
        nu_phi, nu_omega: phase and frequency coupling gains (1/s, 1/s²), 0.1-100.
        eta: amplitude learning rate, 1/s, 0.01-100.
        warm_start: the state an earlier pass over the same walk ended in, instead of the
            priors (offline analysis only).

    Raises:
        ConfigError: a parameter out of range (the message names it).
    """

    def __init__(
        self,
        dt_s: float,
        calibration: PhaseCalibration | None = None,
        oscillators: int = 3,
        nu_phi: float = 10.0,
        nu_omega: float = 1.0,
        eta: float = 1.0,
        warm_start: AfoState | None = None,
    ) -> None:
        check_ranges(
            ("afo.dt_s", dt_s, 0.0005, 0.1),
            ("afo.oscillators", oscillators, 1, 6),
            ("afo.nu_phi", nu_phi, 0.1, 100.0),
            ("afo.nu_omega", nu_omega, 0.1, 100.0),
            ("afo.eta", eta, 0.01, 100.0),
        )
        if warm_start is not None and warm_start.phases_rad.size != oscillators:
            raise ConfigError(
                f"afo.warm_start holds {warm_start.phases_rad.size} oscillators: "
                f"allowed is afo.oscillators = {oscillators}"
            )
        self.calibration = calibration or PhaseCalibration.from_reference(
            harmonics=max(3, oscillators)
        )
        self.dt_s = dt_s
        self._m = int(oscillators)
        self._nu_phi, self._nu_omega, self._eta = nu_phi, nu_omega, eta
        self._k = np.arange(1, self._m + 1, dtype=float)
        self._warm = warm_start
        self.reset()

    @property
    def reference(self) -> PhaseCalibration:
        """The calibration it was built with (for the offline analysis to reverse)."""
        return self.calibration

    def reset(self) -> None:
        """Back to the priors, or to the warm start when one was given."""
        cal, m, warm = self.calibration, self._m, self._warm
        if warm is None:
            amps = np.zeros(m)
            amps[: min(m, cal.harmonics_deg.size)] = cal.harmonics_deg[:m]
            phases, omega, offset = np.zeros(m), TWO_PI / cal.stride_time_s, cal.mean_deg
        else:
            amps, phases = warm.amplitudes_deg.copy(), warm.phases_rad.copy()
            omega, offset = warm.omega_rad_s, warm.offset_deg
        # state: phases (m), omega, amplitudes (m), offset
        self._x = np.concatenate([phases, [omega], amps, [offset]])
        self._t_prev: float | None = None
        self._theta_prev = 0.0
        self._detector = HeelStrikeDetector()
        self.heel_strikes_s: list[float] = []

    def learnt(self) -> AfoState:
        """The state now, to warm-start another pass over the same walk."""
        m, x = self._m, self._x
        return AfoState(x[:m] % TWO_PI, float(x[m]), x[m + 1 : 2 * m + 1].copy(), float(x[-1]))

    def _derivative(
        self, theta_at: Callable[[float], float], x: NDArray[np.float64], t: float
    ) -> NDArray[np.float64]:
        m = self._m
        phi, omega, alpha, alpha0 = x[:m], x[m], x[m + 1 : 2 * m + 1], x[2 * m + 1]
        err = theta_at(t) - (alpha0 + float(np.dot(alpha, np.sin(phi))))
        scaled = err / max(float(np.sum(np.abs(alpha))), 1e-3)
        d_phi = self._k * omega + self._nu_phi * scaled * np.cos(phi)
        d_omega = self._nu_omega * scaled * math.cos(phi[0])
        return np.concatenate([d_phi, [d_omega], self._eta * err * np.sin(phi), [self._eta * err]])

    @property
    def stride_time_s(self) -> float:
        """The learnt stride time, 2π/ω, s."""
        return TWO_PI / max(float(self._x[self._m]), 1e-6)

    def update(self, t_s: float, hip_deg: float) -> PhaseEstimate:
        """Feed one sample of the hip angle (degrees); returns the AFO's gait phase.

        Raises:
            DataError: a non-finite sample.
        """
        check_sample(t_s, hip_deg)
        if self._t_prev is not None:
            t0, th0, h = self._t_prev, self._theta_prev, t_s - self._t_prev

            def theta_at(t: float) -> float:
                return th0 + (hip_deg - th0) * (t - t0) / h

            self._x = rk4_step(lambda t, x: self._derivative(theta_at, x, t), t0, self._x, h)
            low, high = STRIDE_TIME_BOUNDS_S
            self._x[self._m] = float(np.clip(self._x[self._m], TWO_PI / high, TWO_PI / low))
        elif self._warm is None:  # the offset starts at the first sample: a prior may be far off
            self._x[2 * self._m + 1] = hip_deg
        self._t_prev, self._theta_prev = t_s, hip_deg
        phase = ((self._x[0] - self.calibration.fundamental_offset_rad) / TWO_PI) % 1.0
        event = self._detector.update(t_s, phase)
        if event is not None:
            self.heel_strikes_s.append(event)
        return PhaseEstimate(float(phase), self.stride_time_s, event)
