"""The *live* gait-phase estimator: phase, cadence and heel strikes from the hip angle, causal.

This is the estimator the controller runs (one sample per tick, nothing from the future). For
a recorded trial, :func:`controller.phase.tracking.track_phase` replays it sample by sample
(``mode="live"``) or runs the *offline* analysis built on it (``mode="offline"``, the
default there): a learning pass, then warm-started passes forward and backward in time.

**Phase portrait estimator** (:class:`GaitPhaseEstimator`, the seed's oscillator used as a
sensor, docs/science.md §1). The hip angle about its centre and its velocity turn once per stride in
the phase plane; the portrait angle ψ = atan2(−θ'/ω̂, θ − θ_c) is known at every sample, with
no learning. Three calibrations turn it into gait phase:

* *Where 0 % is*: the reference's map ψ → gait % (:class:`~controller.phase.calibration.
  PhaseCalibration`), from the packaged normative data only.
* *The centre* ``θ_c``: the midrange of the last confirmed flexion maximum and extension
  minimum (available half a stride after start, with no window to fill); before the second
  extremum, the first one minus (or plus) the reference's half range; before any, the
  reference's own centre.
* *The cadence* ω̂ = 2π / T̂ "from the period of φ": the time ψ takes to turn once, measured
  at four marks per turn and averaged over the last four (a new full-period measurement
  every quarter stride). Before the first full turn: a straight line through the portrait's
  phase against time, once it spans a third of a stride; before that, the reference's
  stride time.

These priors are what make the first stride of a walk the least accurate. A :class:`WarmStart`
replaces them with what a previous pass over the same walk learnt (centre, half range,
stride time); without one the estimator starts from the reference, as the live loop must.

The gait phase itself is a clock running at 1/T̂ that is pulled toward the portrait's phase
with a weight, the calibration's *confidence* ``(dψ/dp / 2π)²``: around heel strike the hip
hesitates on its flexion plateau, ψ hardly moves over 10-20 % of the stride, and the clock
coasts instead of following a ψ that no longer pins the phase down.

The angle and its velocity come from the same first-order low-pass
(:class:`~controller.phase.front_end.FrontEnd`), so both lag by ``1/(2π f_c) + dt/2``. The
calibration runs the reference cycle through that same filter at the same sampling rate, so
lag and the rounding of sharp corners are in the map; only the change of lag with cadence is
corrected. Heel strike is where the phase wraps from late swing to early stance.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from controller.errors import ConfigError, DataError
from controller.phase.calibration import PhaseCalibration
from controller.phase.events import (
    STRIDE_TIME_BOUNDS_S,
    TWO_PI,
    HeelStrikeDetector,
    PhaseEstimate,
    check_ranges,
    check_sample,
    wrap_pi,
)
from controller.phase.front_end import DEFAULT_CUTOFF_HZ, FrontEnd

MARKS_PER_TURN = 4


@dataclass(frozen=True, slots=True)
class WarmStart:
    """What an earlier pass over the same walk learnt, to start a new pass from.

    Attributes:
        center_deg: centre of the hip's oscillation (midrange of its extrema), degrees.
        half_range_deg: half its peak-to-peak range, degrees (> 0).
        stride_time_s: stride time, s, within the stride bounds (0.4-4 s).
        phase: gait phase at the first sample of the new pass, fraction [0, 1); None to
            take it from the portrait at that sample.

    Raises:
        ConfigError: a centre or phase out of range, a non-positive half range or a stride
            time out of bounds (the message names the field).
    """

    center_deg: float
    half_range_deg: float
    stride_time_s: float
    phase: float | None = None

    def __post_init__(self) -> None:
        low, high = STRIDE_TIME_BOUNDS_S
        check_ranges(
            ("warm_start.center_deg", self.center_deg, -180.0, 180.0),
            ("warm_start.half_range_deg", self.half_range_deg, 1e-3, 180.0),
            ("warm_start.stride_time_s", self.stride_time_s, low, high),
        )
        if self.phase is not None:
            check_ranges(("warm_start.phase", self.phase, 0.0, 1.0))

    def reversed(self) -> WarmStart:
        """The same for the walk played backwards from here: the phase becomes ``1 − p``."""
        phase = None if self.phase is None else (1.0 - self.phase) % 1.0
        return WarmStart(self.center_deg, self.half_range_deg, self.stride_time_s, phase)


class _ClockFit:
    """Stride time before the first full turn: a line through the portrait's phase in time.

    Only samples where the portrait is reliable (confidence ≥ 0.5) count; the phase is
    unwrapped so the line can cross heel strike. Once they span a third of a stride the
    slope is the stride frequency; the reference stride time is the prior until then.
    """

    __slots__ = ("_p_first", "_p_last", "_p_prev", "_sums", "_t0", "_turns")

    MIN_SPAN = 1.0 / 3.0

    def __init__(self) -> None:
        self._sums = [0.0] * 5  # n, t, p, tt, tp (floats: this runs every tick)
        self._p_prev: float | None = None
        self._turns = 0
        self._t0 = 0.0
        self._p_first = self._p_last = 0.0

    def update(self, t_s: float, phase: float, confidence: float) -> float | None:
        if self._p_prev is None:
            self._t0 = t_s
        elif phase - self._p_prev < -0.5:
            self._turns += 1
        elif phase - self._p_prev > 0.5:
            self._turns -= 1
        self._p_prev = phase
        if confidence < 0.5:
            return None
        p, t = phase + self._turns, t_s - self._t0
        if self._sums[0] == 0.0:
            self._p_first = p
        self._p_last = p
        sums = self._sums
        sums[0] += 1.0
        sums[1] += t
        sums[2] += p
        sums[3] += t * t
        sums[4] += t * p
        n, st, sp, stt, stp = sums
        if self._p_last - self._p_first < self.MIN_SPAN or n < 3:
            return None
        slope = (n * stp - st * sp) / (n * stt - st * st)
        low, high = STRIDE_TIME_BOUNDS_S
        return 1.0 / slope if slope > 0.0 and low <= 1.0 / slope <= high else None


class GaitPhaseEstimator:
    """Online gait phase, cadence and heel strikes from the hip angle (see the module doc).

    Args:
        dt_s: sampling interval, s (0.0005-0.1).
        calibration: the reference map; from the default dataset when omitted.
        cutoff_hz: low-pass of angle and velocity, Hz, below the Nyquist frequency.
        hysteresis_fraction: an extremum is confirmed once the angle has moved back by this
            fraction of the half range (0.02-0.5).
        correction_s: time constant with which the phase clock is pulled to the portrait's
            phase where the portrait is reliable, s (0.01-2).
        warm_start: start from what an earlier pass learnt instead of the reference's
            priors (offline analysis only; the live loop has no earlier pass).

    Raises:
        ConfigError: a parameter out of range (the message names it).
    """

    def __init__(
        self,
        dt_s: float,
        calibration: PhaseCalibration | None = None,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        hysteresis_fraction: float = 0.15,
        correction_s: float = 0.1,
        warm_start: WarmStart | None = None,
    ) -> None:
        check_ranges(
            ("phase.dt_s", dt_s, 0.0005, 0.1),
            ("phase.hysteresis_fraction", hysteresis_fraction, 0.02, 0.5),
            ("phase.correction_s", correction_s, 0.01, 2.0),
        )
        if not 0.0 < cutoff_hz < 0.5 / dt_s:
            raise ConfigError(
                f"phase.cutoff_hz = {cutoff_hz!r}: allowed range is 0 < f_c < {0.5 / dt_s:g} Hz"
            )
        exact = calibration or PhaseCalibration.from_reference()
        self.dt_s = dt_s
        self.cutoff_hz = cutoff_hz
        self._exact = exact
        self._filtered = exact.through_front_end(dt_s, cutoff_hz)
        self._gain = min(1.0, dt_s / correction_s)
        self._hysteresis = hysteresis_fraction
        self._warm = warm_start
        self.reset()

    @property
    def calibration(self) -> PhaseCalibration:
        """The map in use: through the filter, or exact once velocities are supplied."""
        return self._exact if self._measured_rate else self._filtered

    @property
    def reference(self) -> PhaseCalibration:
        """The exact calibration it was built with (for the offline analysis to reverse)."""
        return self._exact

    def reset(self) -> None:
        """Back to the start: the reference's priors, or the warm start when one was given."""
        self._measured_rate = False
        cal, warm = self._filtered, self._warm
        self.center_deg = cal.center_deg if warm is None else warm.center_deg
        self.half_range_deg = cal.half_range_deg if warm is None else warm.half_range_deg
        self.stride_time_s = cal.stride_time_s if warm is None else warm.stride_time_s
        self._n = 0
        self._front = FrontEnd(self.dt_s, self.cutoff_hz)
        self._last_max: tuple[float, float] | None = None  # (t, value)
        self._last_min: tuple[float, float] | None = None
        self._cand_max = (0.0, -math.inf)
        self._cand_min = (0.0, math.inf)
        self._expect: str | None = None  # the extremum expected next
        self._t_first = 0.0
        self._psi_unwrapped = 0.0
        self._psi_prev: float | None = None
        self._mark_index: int | None = None
        self._mark_times: deque[float] = deque(maxlen=MARKS_PER_TURN + 1)
        self._full_turn = False
        self._periods: deque[float] = deque(maxlen=MARKS_PER_TURN)
        if warm is not None:  # as if the last extrema and full turns had been seen
            self._last_max = (-math.inf, warm.center_deg + warm.half_range_deg)
            self._last_min = (-math.inf, warm.center_deg - warm.half_range_deg)
            self._periods.extend([warm.stride_time_s] * MARKS_PER_TURN)
            self._full_turn = True
        self._fit = _ClockFit()
        self._detector = HeelStrikeDetector()
        self._phase: float | None = None
        self.heel_strikes_s: list[float] = []
        self._walk_fit = _ClockFit()  # the same line through the whole pass, for learnt()
        self._walk_stride_s: float | None = None
        self._walk_range = (-math.inf, math.inf)  # highest maximum, lowest minimum confirmed

    def learnt(self) -> WarmStart:
        """What this pass has learnt, to warm-start another pass over the same walk.

        Over the whole pass, not just its end (a recorded walk, where the online estimates
        weigh in their priors, single turns and the last extrema): the centre and half range
        of the highest maximum and lowest minimum confirmed (a small bump of the curve, once
        confirmed, can be the last pair), and the stride time of a straight line through the
        portrait's phase against time (:class:`_ClockFit` on every reliable sample); the
        current estimates where the pass saw too little. The phase is the one at the last
        sample fed.
        """
        hi, lo = self._walk_range
        center, half = self.center_deg, self.half_range_deg
        if hi > lo:
            center, half = 0.5 * (hi + lo), max(0.5 * (hi - lo), 1.0)
        stride = self.stride_time_s if self._walk_stride_s is None else self._walk_stride_s
        return WarmStart(center, half, stride, self._phase)

    # -- the pieces ------------------------------------------------------------------------

    def _track_extrema(self, t_s: float, hip_deg: float) -> None:
        """Confirm maxima and minima, alternately, with hysteresis; re-centre on each.

        An extremum is confirmed once the angle has come back by the hysteresis; one at the
        very first sample is not an extremum (the signal was not seen arriving there).
        """
        h = self._hysteresis * self.half_range_deg
        if self._expect != "min":
            if hip_deg > self._cand_max[1]:
                self._cand_max = (t_s, hip_deg)
            if self._cand_max[0] > self._t_first and hip_deg < self._cand_max[1] - h:
                self._last_max, self._expect = self._cand_max, "min"
                hi, lo = self._walk_range
                self._walk_range = (max(hi, self._cand_max[1]), lo)
                self._cand_min = (t_s, hip_deg)
                self._update_center(from_max=True)
                return
        if self._expect != "max":
            if hip_deg < self._cand_min[1]:
                self._cand_min = (t_s, hip_deg)
            if self._cand_min[0] > self._t_first and hip_deg > self._cand_min[1] + h:
                self._last_min, self._expect = self._cand_min, "max"
                hi, lo = self._walk_range
                self._walk_range = (hi, min(lo, self._cand_min[1]))
                self._cand_max = (t_s, hip_deg)
                self._update_center(from_max=False)

    def _update_center(self, from_max: bool) -> None:
        if self._last_max is not None and self._last_min is not None:
            hi, lo = self._last_max[1], self._last_min[1]
            self.center_deg = 0.5 * (hi + lo)
            self.half_range_deg = max(0.5 * (hi - lo), 1.0)
        elif from_max and self._last_max is not None:
            self.center_deg = self._last_max[1] - self.half_range_deg
        elif self._last_min is not None:
            self.center_deg = self._last_min[1] + self.half_range_deg

    def _track_period(self, t_s: float, psi: float) -> float:
        """Unwrap ψ and time each quarter-turn mark; a full turn gives the stride time."""
        if self._psi_prev is None:
            self._psi_unwrapped = psi
        else:
            self._psi_unwrapped += wrap_pi(psi - self._psi_prev)
        self._psi_prev = psi
        step = TWO_PI / MARKS_PER_TURN
        mark = math.floor((self._psi_unwrapped - self.calibration.offset_rad) / step)
        if self._mark_index is None:
            self._mark_index = mark
        elif mark > self._mark_index:  # only forward progress counts
            self._mark_index = mark
            self._mark_times.append(t_s)
            if len(self._mark_times) == MARKS_PER_TURN + 1:
                period = self._mark_times[-1] - self._mark_times[0]
                low, high = STRIDE_TIME_BOUNDS_S
                if low <= period <= high:
                    self._periods.append(period)
                    self.stride_time_s = float(np.mean(self._periods))
                    self._full_turn = True
        return self._psi_unwrapped

    # -- the online step -------------------------------------------------------------------

    def update(
        self, t_s: float, hip_deg: float, hip_rate_deg_s: float | None = None
    ) -> PhaseEstimate:
        """Feed one sample of the clinical hip angle (degrees, flexion +).

        Args:
            t_s: sample time, s (uniform steps of ``dt_s``).
            hip_deg: hip flexion, degrees.
            hip_rate_deg_s: its velocity if measured (deg/s); else differentiated here.

        Raises:
            DataError: a non-finite sample.
        """
        check_sample(t_s, hip_deg)
        if self._n == 0:
            self._t_first = t_s
            self._measured_rate = hip_rate_deg_s is not None
        elif self._measured_rate != (hip_rate_deg_s is not None):
            raise DataError("give the hip velocity with every sample or with none")
        if hip_rate_deg_s is None:
            theta, rate = self._front.update(hip_deg)
        else:
            theta, rate = hip_deg, hip_rate_deg_s
        cal = self.calibration
        settled = (self._n + 1) * self.dt_s > 3.0 * cal.lag_s
        # A warm start knows its phase; it ignores the portrait until the filter has settled.
        coasting = self._warm is not None and self._warm.phase is not None and not settled
        self._track_extrema(t_s, theta)
        omega = TWO_PI / self.stride_time_s
        psi = math.atan2(-rate / omega, theta - self.center_deg)
        if not coasting:
            self._track_period(t_s, psi)
        # The table holds the lag at the reference cadence; correct it for the current one.
        lag_fix = cal.lag_s * (1.0 / self.stride_time_s - 1.0 / cal.stride_time_s)
        measured = (cal.phase_of(psi) + lag_fix) % 1.0
        confidence = cal.confidence(measured)
        if not self._full_turn:  # until ψ has turned once, time the portrait's own phase
            early = self._fit.update(t_s, measured, confidence)
            if early is not None:
                self.stride_time_s = early
        if not coasting:
            self._walk_stride_s = self._walk_fit.update(t_s, measured, confidence) or (
                self._walk_stride_s
            )
        if self._phase is None:
            phase = measured if self._warm is None or self._warm.phase is None else self._warm.phase
        else:  # the clock runs at 1/T; the portrait corrects it where it is reliable
            phase = self._phase + self.dt_s / self.stride_time_s
            if not coasting:
                innovation = (measured - phase + 0.5) % 1.0 - 0.5
                trust = min(confidence, cal.confidence(phase % 1.0))
                phase += self._gain * trust * innovation
        phase %= 1.0
        self._phase = phase
        self._n += 1
        event = self._detector.update(t_s, phase) if settled else None
        if event is not None:
            self.heel_strikes_s.append(event)
        return PhaseEstimate(phase, self.stride_time_s, event)
