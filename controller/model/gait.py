"""Desired hip/knee/ankle trajectories for the swing-leg controllers, indexed by gait phase.

Data. The trajectories come from measured normative gait, shipped in ``controller/data/``
with their notices (``NOTICE.md``):

* ``falisse2019``: Falisse A. et al. (2019), *Rapid predictive simulations with complex
  musculoskeletal models suggest that diverse healthy and pathological human gaits can emerge
  from similar control strategies*, J. R. Soc. Interface 16:20190402,
  doi 10.1098/rsif.2019.0402 (repository antoinefalisse/3dpredictsim). Mean of 11 strides of
  one healthy adult at about 1.24 m/s, stride time about 1.11 s. MIT licence.
* ``dorschky2019``: Dorschky E. et al. (2019), J. Biomech. 95:109278 (repository
  mad-lab-fau/BioMAC-Sim-Toolbox, participant P01, normal walking). 1.29 m/s, stride
  1.2135 s. Apache-2.0 licence.

Both give 100 samples per cycle, phase 0 = heel strike of the same (right) leg, clinical
degrees (hip flexion +, knee flexion +, ankle dorsiflexion +).

One more subject gives only its angles, so it serves the gait-phase calibration
(:func:`reference_hip_curve`) and not the trajectories:

* ``opensim-normal-gait``: the averaged "normal gait" cycle of OpenSim's Tutorial 4
  (repository opensim-org/opensim-core, ``normal_gait.mot``), 51 samples, both legs' angles,
  no stride time. Apache-2.0 licence.

Fit. Each joint's mean curve is fitted, by least squares, with a truncated Fourier series in
phase (period 1), so the reference is smooth and exactly periodic and its velocity and
acceleration are analytic. Angles are handed to controllers in the model convention of
``controller.model.conventions`` (seed 002, Appendix A).

Timing. The stride time at a requested treadmill speed follows our modelling choice
``T = T_ref * (v_ref / v) ** 0.5``, anchored at each dataset's own measured speed and stride
time: stride length and cadence both grow as the square root of speed. The shape of the cycle
(in phase) is kept; only its duration changes.

Sub-phases (seed 002, §5.1.2). Stance runs from heel strike (phase 0) to toe-off, detected
in the vertical ground reaction force. Swing is split where the swing foot passes the stance
leg, taken as the first phase after toe-off at which the swing hip angle crosses the
contralateral (stance) hip angle, the latter being the same mean curve half a cycle later:
``hip_stance(phase) = hip(phase - 0.5)``. Sub-phase 1 runs from toe-off to that split,
sub-phase 2 from the split to heel strike.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError, DataError
from controller.model.conventions import (
    clinical_deg_to_model_rad,
    clinical_rate_to_model,
    model_rad_to_clinical_deg,
)
from controller.model.gait_sources import ANGLE_ONLY_SOURCES as _ANGLE_ONLY_SOURCES
from controller.model.gait_sources import DATASETS, HIP_CURVE_DATASETS
from controller.model.gait_sources import SOURCES as _SOURCES
from controller.model.gait_sources import Source as _Source

DEFAULT_DATASET = "falisse2019"

SPEED_RANGE_KMH: tuple[float, float] = (0.5, 6.0)
"""Treadmill speeds, km/h, for which the cadence–speed relation is offered."""

HARMONICS_RANGE: tuple[int, int] = (1, 25)
"""Fourier harmonics per joint; 25 leaves a 100-sample cycle over-determined (51 unknowns)."""

STRIDE_TIME_RANGE_S: tuple[float, float] = (0.6, 3.0)
"""Accepted stride-time overrides, s."""

TOE_OFF_GRF_FRACTION = 0.02
"""Toe-off is where the vertical GRF falls below this fraction of its stance peak."""

_TWO_PI = 2.0 * math.pi


def _check_range(name: str, value: float, bounds: tuple[float, float], unit: str) -> None:
    """Raise ConfigError unless ``bounds[0] <= value <= bounds[1]`` (NaN fails too)."""
    low, high = bounds
    if not low <= value <= high:
        raise ConfigError(f"{name} must be in {low:g}..{high:g}{unit}, got {value!r}")


def wrap_phase(phase: float) -> float:
    """Wrap a gait phase into ``[0, 1)``: the trajectory is periodic with period 1.

    ``x % 1.0`` can round up to exactly 1.0 for tiny negative ``x``; that is mapped to 0.
    """
    wrapped = phase % 1.0
    return 0.0 if wrapped >= 1.0 else wrapped


@dataclass(frozen=True, slots=True, eq=False)
class NormativeCycle:
    """One dataset's mean gait cycle, as read from the packaged CSV.

    Compared by identity (``eq=False``): element-wise array equality has no single truth value.

    Attributes:
        dataset: name, one of :data:`DATASETS`.
        phase: shape ``(n,)``, fraction of the cycle in ``[0, 1)``, strictly increasing;
            0 = heel strike of this leg.
        angles_deg: shape ``(n, 3)``, mean clinical angles in degrees, columns hip flexion,
            knee flexion, ankle dorsiflexion.
        angles_sd_deg: shape ``(n, 3)``, their between-stride standard deviation, degrees.
        vertical_grf: shape ``(n,)``, mean vertical ground reaction force of the same leg, in
            the file's unit (``vertical_grf_unit``: ``"%BW"`` for Falisse, ``"BW"`` for
            Dorschky). Only its shape matters here (toe-off uses a fraction of the peak).
        speed_m_s: the dataset's walking speed, m/s (from the data README).
        stride_time_s: the dataset's stride time, s (from the data README).
        vertical_grf_unit: ``"%BW"`` (percent body weight) or ``"BW"`` (body weights).

    Raises:
        DataError: from ``__post_init__`` for inconsistent shapes, non-finite values or a
            phase outside ``[0, 1)`` or not increasing.
    """

    dataset: str
    phase: NDArray
    angles_deg: NDArray
    angles_sd_deg: NDArray
    vertical_grf: NDArray
    speed_m_s: float
    stride_time_s: float
    vertical_grf_unit: str = "BW"

    def __post_init__(self) -> None:
        n = self.phase.shape[0] if self.phase.ndim == 1 else -1
        shapes_ok = (
            n >= 2
            and self.angles_deg.shape == (n, 3)
            and self.angles_sd_deg.shape == (n, 3)
            and self.vertical_grf.shape == (n,)
        )
        if not shapes_ok:
            raise DataError(
                f"{self.dataset}: phase must be (n,), angles (n, 3), GRF (n,); got "
                f"{self.phase.shape}, {self.angles_deg.shape}, {self.angles_sd_deg.shape}, "
                f"{self.vertical_grf.shape}"
            )
        arrays = (self.phase, self.angles_deg, self.angles_sd_deg, self.vertical_grf)
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise DataError(f"{self.dataset}: the gait cycle holds non-finite values")
        if self.phase[0] < 0.0 or self.phase[-1] >= 1.0 or np.any(np.diff(self.phase) <= 0.0):
            raise DataError(f"{self.dataset}: phase must increase strictly within [0, 1)")
        if not (self.speed_m_s > 0.0 and self.stride_time_s > 0.0):
            raise DataError(f"{self.dataset}: speed and stride time must be positive")


def _read_csv_columns(text: str, source: str) -> dict[str, NDArray]:
    """Parse a CSV with a header row into float columns keyed by header name."""
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2:
        raise DataError(f"{source}: expected a header and data rows")
    header, body = rows[0], [r for r in rows[1:] if r]
    try:
        values = np.array(body, dtype=float)
    except ValueError as err:
        raise DataError(f"{source}: non-numeric or ragged data rows") from err
    if values.ndim != 2 or values.shape[1] != len(header):
        raise DataError(f"{source}: every row must have {len(header)} fields")
    return {name.strip(): values[:, i] for i, name in enumerate(header)}


def _check_dataset(dataset: str) -> _Source:
    try:
        return _SOURCES[dataset]
    except KeyError:
        raise ConfigError(
            f"gait.dataset must be one of {', '.join(DATASETS)}; got {dataset!r}"
        ) from None


def load_normative_cycle(dataset: str = DEFAULT_DATASET) -> NormativeCycle:
    """Read a packaged normative gait cycle.

    The files are read through :mod:`importlib.resources` so that they are found in an
    installed wheel as well as in a source checkout.

    Args:
        dataset: one of :data:`DATASETS`.

    Returns:
        The cycle with phase as a fraction (``gait_cycle_pct / 100``) and angles in degrees.

    Raises:
        ConfigError: for an unknown dataset name (the message lists :data:`DATASETS`).
        DataError: when the packaged file is missing, malformed or lacks a needed column.
    """
    src = _check_dataset(dataset)
    columns = _read_packaged(src.filename)
    wanted = ("gait_cycle_pct", *src.angle_mean_columns, *src.angle_sd_columns)
    missing = [c for c in (*wanted, src.vertical_grf_column) if c not in columns]
    if missing:
        raise DataError(f"{src.filename}: missing column(s) {', '.join(missing)}")
    return NormativeCycle(
        dataset=dataset,
        phase=columns["gait_cycle_pct"] / 100.0,
        angles_deg=np.column_stack([columns[c] for c in src.angle_mean_columns]),
        angles_sd_deg=np.column_stack([columns[c] for c in src.angle_sd_columns]),
        vertical_grf=columns[src.vertical_grf_column],
        speed_m_s=src.speed_m_s,
        stride_time_s=src.stride_time_s,
        vertical_grf_unit=src.vertical_grf_unit,
    )


def _read_packaged(filename: str) -> dict[str, NDArray]:
    """A packaged CSV's columns, read through importlib.resources (found in a wheel too)."""
    try:
        text = resources.files("controller").joinpath("data", filename).read_text("utf-8")
    except OSError as err:
        raise DataError(f"packaged gait data {filename} cannot be read") from err
    return _read_csv_columns(text, filename)


@dataclass(frozen=True, slots=True, eq=False)
class HipCurve:
    """One reference subject's hip flexion over a closed phase grid, Fourier-smoothed.

    Attributes:
        dataset: one of :data:`HIP_CURVE_DATASETS`.
        phase: the grid, fraction of the cycle, 0 to 1 inclusive.
        hip_deg: clinical hip flexion on it, degrees.
        slope_deg: its derivative in phase, degrees per cycle.
        stride_time_s: the subject's stride time, s; None where the source gives none.
    """

    dataset: str
    phase: NDArray
    hip_deg: NDArray
    slope_deg: NDArray
    stride_time_s: float | None


def reference_hip_curve(dataset: str, samples: int = 1000, harmonics: int = 8) -> HipCurve:
    """A packaged subject's hip curve, fitted as :meth:`GaitReference.from_dataset` fits it.

    Raises:
        ConfigError: an unknown dataset (the message lists :data:`HIP_CURVE_DATASETS`).
        DataError: the packaged file cannot be read or lacks the hip column.
    """
    if dataset in _SOURCES:
        cycle = load_normative_cycle(dataset)
        phase, hip, stride = cycle.phase, cycle.angles_deg[:, 0], cycle.stride_time_s
    elif dataset in _ANGLE_ONLY_SOURCES:
        filename, column = _ANGLE_ONLY_SOURCES[dataset]
        columns = _read_packaged(filename)
        if column not in columns or "gait_cycle_pct" not in columns:
            raise DataError(f"{filename}: missing column(s) gait_cycle_pct or {column}")
        phase, hip, stride = columns["gait_cycle_pct"] / 100.0, columns[column], None
    else:
        raise ConfigError(
            f"gait.dataset must be one of {', '.join(HIP_CURVE_DATASETS)}; got {dataset!r}"
        )
    mean, cos_a, sin_a = _fit_fourier(phase, hip[:, None], harmonics)
    k = np.arange(1, harmonics + 1)
    grid = np.arange(samples + 1) / samples
    angle = _TWO_PI * np.outer(grid, k)
    curve = mean[0] + np.cos(angle) @ cos_a[:, 0] + np.sin(angle) @ sin_a[:, 0]
    slope = _TWO_PI * (np.cos(angle) @ (k * sin_a[:, 0]) - np.sin(angle) @ (k * cos_a[:, 0]))
    return HipCurve(dataset, grid, curve, slope, stride)


def stride_time_from_speed(speed_kmh: float, cycle: NormativeCycle) -> float:
    """Stride time at a walking speed, from the dataset's own speed and stride time.

    Our modelling choice: ``T = T_ref * (v_ref / v) ** 0.5``, with ``v_ref`` and ``T_ref``
    the dataset's measured speed and stride time. Stride length ``v * T`` then grows as
    ``sqrt(v)`` and cadence ``1 / T`` likewise, a simple power law that keeps the dataset's own
    point exact and spreads a speed change evenly over step length and cadence.

    Args:
        speed_kmh: walking (treadmill) speed, km/h.
        cycle: the dataset that anchors the relation.

    Returns:
        Stride time (heel strike to heel strike of the same leg), s.

    Raises:
        ConfigError: naming ``gait.speed_kmh`` when the speed is outside 0.5..6.0 km/h.
    """
    _check_range("gait.speed_kmh", speed_kmh, SPEED_RANGE_KMH, " km/h")
    return cycle.stride_time_s * math.sqrt(cycle.speed_m_s / (speed_kmh / 3.6))


def _first_downcrossing(phase: NDArray, y: NDArray, start: float) -> float | None:
    """First phase in ``[start, 1)`` where the periodic samples ``y`` fall through zero.

    The cycle is closed by repeating the first sample at phase 1; the crossing is linearly
    interpolated between the two samples that bracket it. ``None`` when there is none.
    """
    ph = np.append(phase, 1.0)
    yy = np.append(y, y[0])
    for i in np.flatnonzero((yy[:-1] > 0.0) & (yy[1:] <= 0.0)):
        crossing = ph[i] + (ph[i + 1] - ph[i]) * yy[i] / (yy[i] - yy[i + 1])
        if start <= crossing < 1.0:
            return float(crossing)
    return None


def toe_off_phase(cycle: NormativeCycle) -> float:
    """Toe-off: where the vertical GRF first falls below 2 % of its peak after that peak.

    A fraction of the peak, not an absolute force, so the unit of the file does not matter;
    heel strike is phase 0 by the data's definition.

    Raises:
        DataError: when the GRF never falls below the threshold after its peak.
    """
    peak = int(np.argmax(cycle.vertical_grf))
    threshold = TOE_OFF_GRF_FRACTION * cycle.vertical_grf[peak]
    crossing = _first_downcrossing(cycle.phase, cycle.vertical_grf - threshold, cycle.phase[peak])
    if crossing is None:
        raise DataError(f"{cycle.dataset}: no toe-off found in the vertical GRF")
    return crossing


def subphase_split_phase(cycle: NormativeCycle, toe_off: float) -> float:
    """Where the swing foot passes the stance leg: swing hip crosses the stance hip.

    The stance (contralateral) hip is the same mean curve half a cycle away,
    ``hip(phase - 0.5)``, linearly interpolated on the periodic data. During swing the swing
    hip flexes while the stance hip extends, so the difference ``stance - swing`` falls
    through zero once. The thighs cross near the knee-flexion peak, before the feet do, so
    the split comes early in swing (phase 0.74 for Falisse, 0.70 for Dorschky). If no
    crossing lies between toe-off and heel strike, the middle of swing,
    ``(toe_off + 1) / 2``, is used instead.
    """
    hip = cycle.angles_deg[:, 0]
    stance_hip = np.interp(cycle.phase - 0.5, cycle.phase, hip, period=1.0)
    crossing = _first_downcrossing(cycle.phase, stance_hip - hip, toe_off)
    return 0.5 * (toe_off + 1.0) if crossing is None else crossing


def _fit_fourier(phase: NDArray, values: NDArray, harmonics: int) -> tuple[NDArray, ...]:
    """Least-squares Fourier series (period 1) through ``values`` (n, m).

    Returns:
        ``(mean (m,), cos_amplitudes (harmonics, m), sin_amplitudes (harmonics, m))``.
    """
    angle = _TWO_PI * np.outer(phase, np.arange(1, harmonics + 1))
    basis = np.hstack([np.ones((phase.size, 1)), np.cos(angle), np.sin(angle)])
    coef, *_ = np.linalg.lstsq(basis, values, rcond=None)
    return coef[0], coef[1 : harmonics + 1], coef[harmonics + 1 :]


@dataclass(frozen=True, slots=True, eq=False)
class ReferenceSample:
    """The desired state of the swing leg at one gait phase, in the model convention.

    Not validated in ``__post_init__``: it is built only by :meth:`GaitReference.sample`, at
    200 Hz, from values that are valid by construction.

    Attributes:
        phase: fraction of the gait cycle, ``[0, 1)``.
        subphase: 0 stance, 1 swing from toe-off until the swing foot passes the stance leg,
            2 from there until heel strike.
        q_rad: shape ``(3,)``, model angles ``[theta_H, theta_K, theta_A]``, rad.
        qd_rad_s: shape ``(3,)``, their time derivative, rad/s.
        qdd_rad_s2: shape ``(3,)``, their second time derivative, rad/s².
    """

    phase: float
    subphase: int
    q_rad: NDArray
    qd_rad_s: NDArray
    qdd_rad_s2: NDArray


@dataclass(frozen=True, slots=True)
class GaitReference:
    """Smooth periodic hip/knee/ankle reference built from a normative dataset.

    Build it with :meth:`from_dataset`. The Fourier coefficients are stored already mapped to
    the model convention and scaled for ``q``, ``q'`` and ``q''`` side by side, so that one
    evaluation is one cosine and one small matrix product (``sample`` runs at 200 Hz).
    Equality and hashing use the public fields only: the coefficients follow from them.

    Attributes:
        dataset: the dataset's name.
        speed_kmh: walking speed the timing was derived for, km/h.
        stride_time_s: stride time (heel strike to heel strike), s.
        toe_off_phase: toe-off, fraction of the cycle, from the data's vertical GRF.
        subphase_split_phase: start of swing sub-phase 2, fraction of the cycle.
        harmonics: Fourier harmonics per joint.

    Raises:
        ConfigError: from ``__post_init__`` for an out-of-range field (the message names it).
    """

    dataset: str
    speed_kmh: float
    stride_time_s: float
    toe_off_phase: float
    subphase_split_phase: float
    harmonics: int
    _omega: NDArray = field(repr=False, compare=False)
    _shift: NDArray = field(repr=False, compare=False)
    _coef: NDArray = field(repr=False, compare=False)
    _constant: NDArray = field(repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_dataset(self.dataset)
        _check_range("gait.speed_kmh", self.speed_kmh, SPEED_RANGE_KMH, " km/h")
        _check_range("gait.harmonics", self.harmonics, HARMONICS_RANGE, "")
        if not (math.isfinite(self.stride_time_s) and self.stride_time_s > 0.0):
            raise ConfigError(f"gait.stride_time_s must be > 0 s, got {self.stride_time_s!r}")
        if not 0.0 < self.toe_off_phase < self.subphase_split_phase < 1.0:
            raise ConfigError(
                "gait.toe_off_phase and gait.subphase_split_phase must satisfy "
                f"0 < toe-off < split < 1, got {self.toe_off_phase!r}, "
                f"{self.subphase_split_phase!r}"
            )
        n = 2 * self.harmonics
        shapes = (self._omega.shape, self._shift.shape, self._coef.shape, self._constant.shape)
        if shapes != ((n,), (n,), (n, 9), (9,)):
            raise ConfigError("GaitReference coefficients do not match gait.harmonics")

    @classmethod
    def from_dataset(
        cls,
        dataset: str = DEFAULT_DATASET,
        speed_kmh: float = 1.9,
        harmonics: int = 8,
        stride_time_s: float | None = None,
    ) -> GaitReference:
        """Fit the dataset's mean curves and time them for a walking speed.

        Args:
            dataset: one of :data:`DATASETS`.
            speed_kmh: treadmill speed, km/h, 0.5..6.0 (1.9 km/h in the seed's experiment).
            harmonics: Fourier harmonics per joint, 1..25; 8 reproduces the mean within 1 deg.
            stride_time_s: measured stride time, s, 0.6..3.0, to use instead of the
                cadence–speed relation of :func:`stride_time_from_speed`.

        Raises:
            ConfigError: unknown dataset, or speed, harmonics or stride time out of range
                (the message names ``gait.<field>`` and the allowed values).
            DataError: when the packaged data cannot be read or give no toe-off.
        """
        cycle = load_normative_cycle(dataset)
        if isinstance(harmonics, bool) or not isinstance(harmonics, int | np.integer):
            low, high = HARMONICS_RANGE
            raise ConfigError(
                f"gait.harmonics must be an integer in {low}..{high}, got {harmonics!r}"
            )
        _check_range("gait.harmonics", harmonics, HARMONICS_RANGE, "")
        if stride_time_s is None:
            stride_time_s = stride_time_from_speed(speed_kmh, cycle)
        else:
            _check_range("gait.stride_time_s", stride_time_s, STRIDE_TIME_RANGE_S, " s")
        toe_off = toe_off_phase(cycle)

        mean_deg, cos_deg, sin_deg = _fit_fourier(cycle.phase, cycle.angles_deg, harmonics)
        # Harmonic amplitudes carry the sign of the convention change but not its offset.
        a = clinical_rate_to_model(np.deg2rad(cos_deg))
        b = clinical_rate_to_model(np.deg2rad(sin_deg))
        omega = _TWO_PI * np.arange(1, harmonics + 1)  # rad per unit phase
        w = (omega / stride_time_s)[:, None]  # rad/s
        cos_coef = np.hstack([a, w * b, -(w**2) * a])  # multiplies cos(omega * phase)
        sin_coef = np.hstack([b, -w * a, -(w**2) * b])  # multiplies sin(omega * phase)
        return cls(
            dataset=dataset,
            speed_kmh=float(speed_kmh),
            stride_time_s=float(stride_time_s),
            toe_off_phase=toe_off,
            subphase_split_phase=subphase_split_phase(cycle, toe_off),
            harmonics=int(harmonics),
            # sin(x) = cos(x - pi/2): one cosine of 2 * harmonics angles and one product.
            _omega=np.concatenate([omega, omega]),
            _shift=np.repeat([0.0, 0.5 * math.pi], harmonics),
            _coef=np.vstack([cos_coef, sin_coef]),
            _constant=np.concatenate([clinical_deg_to_model_rad(mean_deg), np.zeros(6)]),
        )

    def _evaluate(self, phase: float | NDArray) -> NDArray:
        """``[q, q', q'']`` in the model convention, stacked on the last axis.

        ``phase`` is a float (result ``(9,)``) or an array of shape ``(..., 1)`` whose trailing
        axis broadcasts against the harmonics (result ``(..., 9)``).
        """
        return np.dot(np.cos(phase * self._omega - self._shift), self._coef) + self._constant

    def clinical_deg(self, phase: ArrayLike) -> NDArray:
        """Fitted clinical angles (hip flexion, knee flexion, ankle dorsiflexion), degrees.

        Args:
            phase: gait phase(s), any shape; wrapped modulo 1.

        Returns:
            Shape ``phase.shape + (3,)``.
        """
        q = self._evaluate(np.mod(np.asarray(phase, dtype=float), 1.0)[..., None])[..., :3]
        return model_rad_to_clinical_deg(q)

    def sample(self, phase: float) -> ReferenceSample:
        """Desired model-convention angles, velocities and accelerations at one phase.

        Args:
            phase: gait phase, wrapped modulo 1.
        """
        p = wrap_phase(phase)
        out = self._evaluate(p)
        return ReferenceSample(p, self._subphase_wrapped(p), out[:3], out[3:6], out[6:])

    def sample_many(self, phase: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """Vectorised :meth:`sample`: ``(q_rad, qd_rad_s, qdd_rad_s2)``, each ``(n, 3)``.

        Args:
            phase: gait phases, flattened to ``(n,)``; wrapped modulo 1.
        """
        out = self._evaluate(np.mod(np.asarray(phase, dtype=float).reshape(-1, 1), 1.0))
        return out[:, :3], out[:, 3:6], out[:, 6:]

    def _subphase_wrapped(self, p: float) -> int:
        if p < self.toe_off_phase:
            return 0
        return 1 if p < self.subphase_split_phase else 2

    def subphase(self, phase: float) -> int:
        """0 in stance, 1 from toe-off to the split, 2 from the split to heel strike.

        Args:
            phase: gait phase, wrapped modulo 1.
        """
        return self._subphase_wrapped(wrap_phase(phase))

    @property
    def swing_duration_s(self) -> float:
        """Duration of swing (toe-off to heel strike), s."""
        return (1.0 - self.toe_off_phase) * self.stride_time_s

    def phase_at_time_in_swing(self, t_s: float) -> float:
        """Gait phase reached ``t_s`` seconds after toe-off, at this reference's stride time.

        Past :attr:`swing_duration_s` (or before toe-off, for negative times) the phase wraps
        into stance, as the cycle is periodic.
        """
        return wrap_phase(self.toe_off_phase + t_s / self.stride_time_s)
