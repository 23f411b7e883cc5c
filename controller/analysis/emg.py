"""EMG envelope as in seed 002 §3.3 (docs/science.md §6).

The seed processed its 2 kHz EMG in MATLAB: the moving mean of the signal is subtracted (the
DC bias), the result is full-wave rectified, low-passed by a 2nd-order Butterworth filter at
2 Hz, and normalised to the largest value of the experiment. Here:

* the moving mean is centred and shrinks at the ends of the recording, as MATLAB's
  ``movmean`` does (an even window has one sample more before the centre than after);
* the low-pass runs forwards and backwards (``scipy.signal.sosfiltfilt``, second-order
  sections), so it shifts nothing in time: a burst stays where the muscle fired. Run twice,
  its magnitude response is ``1 / (1 + (f / 2 Hz)⁴)``;
* normalisation (:func:`normalise_to_max`) divides every trial's envelope of a muscle by
  that muscle's largest envelope value over all trials of the experiment, so conditions stay
  comparable (1 = the most the muscle did anywhere in the experiment).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import butter, sosfiltfilt

from controller.errors import ConfigError, DataError
from controller.phase.events import check_ranges

SEED_LOWPASS_HZ = 2.0
"""Cut-off of the envelope's low-pass filter, Hz (seed 002 §3.3)."""
SEED_FILTER_ORDER = 2
"""Order of the Butterworth low-pass (seed 002 §3.3); run forwards and backwards."""
DEFAULT_MEAN_WINDOW_S = 1.0
"""Moving-mean window subtracted as the DC bias, s. The seed does not give it; 1 s removes
a drifting offset (a high-pass near 0.4 Hz) and leaves the EMG's 20-450 Hz band untouched."""
MEAN_WINDOW_RANGE_S = (0.01, 60.0)


def moving_mean(x: ArrayLike, window: int) -> NDArray[np.float64]:
    """Centred moving mean over ``window`` samples, shrinking at the ends (MATLAB ``movmean``).

    Raises:
        ConfigError: a window below 1 sample.
    """
    if window < 1:
        raise ConfigError(f"moving-mean window = {window} samples: allowed range is >= 1")
    y = np.asarray(x, dtype=float)
    before, after = window // 2, (window - 1) // 2
    cum = np.r_[0.0, np.cumsum(y)]
    i = np.arange(y.size)
    lo = np.maximum(i - before, 0)
    hi = np.minimum(i + after + 1, y.size)
    return (cum[hi] - cum[lo]) / (hi - lo)


def emg_envelope(
    emg: ArrayLike, rate_hz: float, mean_window_s: float = DEFAULT_MEAN_WINDOW_S
) -> NDArray[np.float64]:
    """The seed's envelope of one raw EMG channel, before normalisation (same units).

    Args:
        emg: raw EMG samples (V or mV), uniform at ``rate_hz``.
        rate_hz: sample rate, Hz (at least 20 Hz: ten times the cut-off).
        mean_window_s: moving-mean window subtracted first, s (0.01-60).

    Raises:
        ConfigError: a rate or window out of range.
        DataError: fewer samples than the filter needs, or non-finite samples.
    """
    check_ranges(
        ("emg rate_hz", rate_hz, 10.0 * SEED_LOWPASS_HZ, 100_000.0),
        ("emg_mean_window_s", mean_window_s, *MEAN_WINDOW_RANGE_S),
    )
    x = np.asarray(emg, dtype=float)
    sos = butter(SEED_FILTER_ORDER, SEED_LOWPASS_HZ, btype="lowpass", fs=rate_hz, output="sos")
    if x.ndim != 1 or x.size <= 3 * (2 * len(sos) + 1):
        raise DataError(f"an EMG channel needs more than {3 * (2 * len(sos) + 1)} samples")
    if not np.all(np.isfinite(x)):
        raise DataError("the EMG channel holds non-finite samples")
    window = max(1, round(mean_window_s * rate_hz))
    rectified = np.abs(x - moving_mean(x, window))
    return sosfiltfilt(sos, rectified)


def normalise_to_max(
    envelopes: Mapping[str, Sequence[NDArray[np.float64]]],
) -> dict[str, list[NDArray[np.float64]]]:
    """Each muscle's envelopes divided by that muscle's maximum over all of them.

    Args:
        envelopes: muscle name -> one envelope per trial of the experiment.

    Raises:
        DataError: a muscle whose envelopes are nowhere above zero (a dead channel).
    """
    out: dict[str, list[NDArray[np.float64]]] = {}
    for muscle, per_trial in envelopes.items():
        peak = max((float(np.max(e)) for e in per_trial), default=0.0)
        if not peak > 0.0:
            raise DataError(f"EMG {muscle!r}: the envelope is nowhere above zero in any trial")
        out[muscle] = [e / peak for e in per_trial]
    return out
