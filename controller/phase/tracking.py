"""Gait phase over a whole recorded trial: replayed as the live loop would, or analysed offline.

* ``mode="live"``: the causal estimator runs once, sample by sample, exactly as in the
  controller (:class:`~controller.phase.estimation.GaitPhaseEstimator`, or the AFO baseline of
  :mod:`controller.phase.afo`). Its first stride is a warm-up: centre, cadence and the walker's own
  range are still being learnt, and a heel strike in the first samples cannot be seen.
* ``mode="offline"`` (the default here and for ``exotutor phase``): a recorded trial may use
  the whole recording. The same causal estimator, unchanged, makes six passes:

  1. *learn*: forward from the reference's priors, exactly as live;
  2. *backward*: on the recording played backwards, with the reversed calibration
     (:meth:`~controller.phase.calibration.PhaseCalibration.reversed`), warm-started with
     what pass 1 ended with (centre, range, cadence, phase at the last sample); it ends at
     the first sample knowing the phase there;
  3. *forward*: from the first sample again, warm-started with what pass 2 ended with: it
     has no warm-up, and its phase is the live estimator's steady-state phase;
  4. *the walker's own curve*: a Fourier fit of the hip angle against pass 3's phase
     (:meth:`~controller.phase.calibration.PhaseCalibration.from_walk`), whose 0 % is where
     the forward estimator puts it;
  5. *backward* again, with that curve reversed, warm-started from pass 3's end. Crossing
     the flexion plateau at heel strike backwards along the reference's curve would land
     where the reference, not the walker, is (a few % of the stride off for a walker whose
     hip differs from the reference's); along the walker's own curve it lands where the
     forward estimator would;
  6. *forward*, with the reference as in pass 3, warm-started from pass 5's end: the result.

  If the recording does not cover every tenth of the cycle, passes 4-6 are skipped and pass
  3 is the result. Heel strikes are read from the phase track
  (:func:`~controller.phase.events.heel_strikes_of`), so one in the first samples of a
  recording is found too. The passes use the live estimator's own parameters; what each
  pass hands on is :meth:`GaitPhaseEstimator.learnt` (whole-pass range and cadence). One
  choice is added: the walker's curve has 8 Fourier terms, as the gait module's fit of the
  packaged references (on synthetic walks 6 and 8 did alike, 4 under-fits, 10 over-fits
  recordings of 1.3 strides). The design was chosen on synthetic walks built from the
  packaged reference curves only, never on recorded trials.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError, DataError
from controller.phase.afo import AdaptiveFrequencyOscillator
from controller.phase.calibration import PhaseCalibration
from controller.phase.estimation import GaitPhaseEstimator
from controller.phase.events import PhaseEstimate, heel_strikes_of
from controller.phase.trials import check_samples

MODES = ("offline", "live")
ESTIMATORS = ("portrait", "afo")


class _Warm(Protocol):
    """What a pass learnt (:class:`~controller.phase.estimation.WarmStart` or
    :class:`~controller.phase.afo.AfoState`)."""

    @property
    def stride_time_s(self) -> float: ...

    def reversed(self) -> _Warm: ...


class _Estimator(Protocol):
    heel_strikes_s: list[float]

    @property
    def reference(self) -> PhaseCalibration: ...

    def update(self, t_s: float, hip_deg: float) -> PhaseEstimate: ...

    def learnt(self) -> _Warm: ...


@dataclass(frozen=True, slots=True, eq=False)
class PhaseTrack:
    """An estimator run over a whole recording.

    Attributes:
        t_s: sample times, s. phase: gait phase per sample, fraction [0, 1).
        stride_time_s: the stride-time estimate per sample, s.
        heel_strikes_s: detected heel strikes, s.
        mode: ``"offline"`` or ``"live"`` (see the module doc).
        stride_s: the recording's stride time, s: live, the latest online estimate (what the
            controller knows at the end); offline, the last pass's estimate over the whole
            recording (:meth:`GaitPhaseEstimator.learnt`).
    """

    t_s: NDArray[np.float64]
    phase: NDArray[np.float64]
    stride_time_s: NDArray[np.float64]
    heel_strikes_s: tuple[float, ...]
    mode: str
    stride_s: float

    @property
    def cadence_steps_per_min(self) -> float:
        """Two steps per stride of :attr:`stride_s`."""
        return 120.0 / self.stride_s


class _Passes:
    """Builds and runs one kind of estimator over one recording, forwards or backwards."""

    def __init__(
        self,
        estimator: str,
        options: Mapping[str, Any],
        t: NDArray[np.float64],
        y: NDArray[np.float64],
        dt_s: float,
    ) -> None:
        if estimator not in ESTIMATORS:
            raise ConfigError(
                f"estimator = {estimator!r}: allowed values are {', '.join(ESTIMATORS)}"
            )
        self._kind = GaitPhaseEstimator if estimator == "portrait" else AdaptiveFrequencyOscillator
        self._options = dict(options)
        self._t, self._y, self._dt_s = t, y, dt_s

    def run(
        self,
        calibration: PhaseCalibration | None = None,
        warm_start: _Warm | None = None,
        backwards: bool = False,
    ) -> tuple[_Estimator, NDArray[np.float64], NDArray[np.float64]]:
        """One pass: (the estimator at its end, phase and stride time per sample, in the
        pass's own direction of time)."""
        kwargs = dict(self._options)
        if calibration is not None:
            kwargs["calibration"] = calibration
        if warm_start is not None:
            kwargs["warm_start"] = warm_start
        est: _Estimator = self._kind(self._dt_s, **kwargs)
        t, y = self._t, self._y
        if backwards:
            t, y = t[0] + t[-1] - t[::-1], y[::-1]
        phase, stride = np.empty(t.size), np.empty(t.size)
        for i, (ti, yi) in enumerate(zip(t, y, strict=True)):
            e = est.update(float(ti), float(yi))
            phase[i], stride[i] = e.phase, e.stride_time_s
        return est, phase, stride

    def backward_then_forward(
        self, backward_cal: PhaseCalibration, forward_cal: PhaseCalibration, warm: _Warm
    ) -> tuple[_Estimator, NDArray[np.float64], NDArray[np.float64]]:
        """A backward pass from the last sample warm-started with ``warm`` (learnt there),
        then a forward pass warm-started with what the backward pass learnt at the first."""
        back, _, _ = self.run(backward_cal.reversed(), warm.reversed(), backwards=True)
        return self.run(forward_cal, back.learnt().reversed())


def track_phase(
    t_s: ArrayLike,
    hip_deg: ArrayLike,
    estimator: str = "portrait",
    mode: str = "offline",
    **options: Any,
) -> PhaseTrack:
    """Gait phase, stride time and heel strikes of a recording (see the module doc).

    Args:
        t_s: sample times, s, uniform.
        hip_deg: clinical hip flexion, degrees.
        estimator: ``"portrait"`` (:class:`GaitPhaseEstimator`) or ``"afo"``
            (:class:`AdaptiveFrequencyOscillator`).
        mode: ``"offline"`` (the whole recording, forwards and backwards) or ``"live"``
            (causal, one pass, as the controller runs it).
        options: keyword arguments of that estimator's constructor, except ``warm_start``
            (a ``calibration`` is reversed for the backward passes).

    Raises:
        ConfigError: an unknown estimator or mode, or an option out of range.
        DataError: fewer than 10 samples, non-finite values, non-uniform time.
    """
    if mode not in MODES:
        raise ConfigError(f"mode = {mode!r}: allowed values are {', '.join(MODES)}")
    if "warm_start" in options:
        raise ConfigError("warm_start: not an option of track_phase (the offline mode sets it)")
    t, y, dt = check_samples(t_s, hip_deg)
    passes = _Passes(estimator, options, t, y, dt)
    learn, phase, stride = passes.run()
    if mode == "live":
        strikes = tuple(learn.heel_strikes_s)
        return PhaseTrack(t, phase, stride, strikes, mode, float(stride[-1]))
    last, phase, stride = _offline(passes, learn, y)
    strikes = tuple(float(h) for h in heel_strikes_of(t, phase))
    return PhaseTrack(t, phase, stride, strikes, mode, float(last.learnt().stride_time_s))


def _offline(
    passes: _Passes, learn: _Estimator, y: NDArray[np.float64]
) -> tuple[_Estimator, NDArray[np.float64], NDArray[np.float64]]:
    """Passes 2-6 of the module doc, after the learning pass ``learn``: the last pass's
    estimator, and its phase and stride time per sample."""
    reference = learn.reference
    est, phase, stride = passes.backward_then_forward(reference, reference, learn.learnt())
    try:
        own = PhaseCalibration.from_walk(phase, y, est.learnt().stride_time_s)
    except DataError:  # too short to cover the cycle: pass 3 is the answer
        return est, phase, stride
    return passes.backward_then_forward(own, reference, est.learnt())
