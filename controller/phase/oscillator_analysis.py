"""Measuring and checking the phase oscillator (docs/science.md §1): what a run did, and why it must.

* :func:`measure_cycles`: amplitude and frequency of the last N cycles (interpolated zero
  crossings for the period, parabolic peaks for the amplitude, so a 2 ms step measures to
  better than 0.01 %).
* :func:`settling_time`: after a switch, when the cycle amplitudes stay in a band.
* :func:`radial_spread`: width of the steady orbit in amplitude units (rad).
* :func:`annulus_check` / :func:`find_annulus`: the Poincaré–Bendixson annulus
  ``k1 ≤ V ≤ k2`` with ``V = (ω² x² + x'²)/2`` of docs/science.md §1, checked on a grid of φ, and
  :func:`trapping_annulus`, the same argument with boundaries made of trajectory arcs (the
  return map on the section ``x' = 0``), which also covers ``ω ≠ ωn``.
* :func:`identify_log_decrement` / :func:`identify_least_squares`: ζ and ωn from a recorded
  step response, as seed 000 §3 did for its pendulum.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from controller.errors import ConfigError, DataError
from controller.model.integrators import rk4_step
from controller.phase.oscillator import OscillatorSetting, SecondOrderPlant, forcing, steady_radius

DEFAULT_CYCLES = 10
SETTLING_BAND = 0.02
"""Settled: every later cycle amplitude within 2 % of the final one (the usual 2 % band)."""


@dataclass(frozen=True, slots=True)
class CycleMeasurement:
    """Steady-state amplitude (rad) and frequency (rad/s) over ``cycles`` whole cycles."""

    amplitude_rad: float
    omega_rad_s: float
    cycles: int


def _upward_crossings(t: NDArray, y: NDArray) -> NDArray:
    """Times where ``y`` crosses zero upwards, linearly interpolated between samples."""
    i = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    return t[i] + (t[i + 1] - t[i]) * (-y[i]) / (y[i + 1] - y[i])


def _parabolic_extremum(y: NDArray, i: int) -> float:
    """Value at the vertex of the parabola through samples ``i - 1, i, i + 1``."""
    if i <= 0 or i >= y.size - 1:
        return float(y[i])
    a, b, c = y[i - 1], y[i], y[i + 1]
    denom = a - 2.0 * b + c
    return float(b) if denom == 0.0 else float(b - 0.125 * (a - c) ** 2 / denom)


def measure_cycles(
    t_s: NDArray[np.float64], x: NDArray[np.float64], cycles: int = DEFAULT_CYCLES
) -> CycleMeasurement:
    """Amplitude and frequency of the last ``cycles`` cycles of ``x(t)``.

    The period is the time between interpolated upward crossings of the window's mean; the
    amplitude the mean half peak-to-peak of each cycle, peaks refined by a parabola.

    Raises:
        ConfigError: ``cycles`` below 1.
        DataError: fewer than ``cycles`` whole cycles in the record.
    """
    if cycles < 1:
        raise ConfigError(f"cycles = {cycles}: allowed range is >= 1")
    y = x - np.mean(x)
    ups = _upward_crossings(t_s, y)
    if ups.size < 2:
        raise DataError("the record holds no whole oscillation cycle")
    y = x - np.mean(x[t_s >= ups[max(0, ups.size - cycles - 1)]])  # centre on the window
    ups = _upward_crossings(t_s, y)
    if ups.size < cycles + 1:
        raise DataError(f"the record holds {max(ups.size - 1, 0)} whole cycles, {cycles} needed")
    ups = ups[-(cycles + 1) :]
    halves = []
    for a, b in itertools.pairwise(ups):
        idx = np.flatnonzero((t_s >= a) & (t_s < b))
        seg = y[idx]
        hi = _parabolic_extremum(y, int(idx[np.argmax(seg)]))
        lo = _parabolic_extremum(y, int(idx[np.argmin(seg)]))
        halves.append(0.5 * (hi - lo))
    period = (ups[-1] - ups[0]) / cycles
    return CycleMeasurement(float(np.mean(halves)), 2.0 * math.pi / period, cycles)


def instantaneous_amplitude(
    x: NDArray[np.float64], xd: NDArray[np.float64], omega_rad_s: float | NDArray
) -> NDArray[np.float64]:
    """``r / ω = sqrt(x² + (x'/ω)²)``: the amplitude the orbit has at each sample, rad."""
    return np.hypot(x, xd / omega_rad_s)


def radial_spread(
    x: NDArray[np.float64],
    xd: NDArray[np.float64],
    omega_rad_s: float | NDArray,
    coverage: float = 0.95,
) -> float:
    """Width of the band the steady orbit fills, in amplitude units (rad).

    The central ``coverage`` of the instantaneous amplitude :func:`instantaneous_amplitude`
    (95 %: the 2.5th to 97.5th percentile), rather than max − min, so one extreme draw of
    the noise does not decide it. Zero on an exact limit cycle.

    Raises:
        ConfigError: ``coverage`` outside 0.5-1.
    """
    if not 0.5 <= coverage <= 1.0:
        raise ConfigError(f"coverage = {coverage}: allowed range is 0.5-1")
    a = instantaneous_amplitude(x, xd, omega_rad_s)
    tail = 50.0 * (1.0 - coverage)
    low, high = np.percentile(a, [tail, 100.0 - tail])
    return float(high - low)


def cycle_amplitudes(t_s: NDArray, x: NDArray) -> tuple[NDArray, NDArray]:
    """Half peak-to-peak amplitude of each cycle between upward crossings, and its end time."""
    ups = _upward_crossings(t_s, x)
    amps, ends = [], []
    for a, b in itertools.pairwise(ups):
        seg = x[(t_s >= a) & (t_s < b)]
        if seg.size >= 3:
            amps.append(0.5 * (seg.max() - seg.min()))
            ends.append(b)
    return np.asarray(amps), np.asarray(ends)


def settling_time(
    t_s: NDArray[np.float64],
    x: NDArray[np.float64],
    t_switch_s: float,
    final_amplitude_rad: float,
    band: float = SETTLING_BAND,
) -> float:
    """Time from a switch until every later cycle amplitude stays within ``band`` of the final.

    Cycle by cycle (half peak-to-peak between upward zero crossings), the settling of the
    amplitude envelope; the frequency locks within a cycle (the phase drives the forcing).

    Returns:
        Seconds after ``t_switch_s`` at which the first cycle of the settled tail ends, 0 when
        the first cycle after the switch is already in the band.

    Raises:
        DataError: the record after the switch holds no whole cycle or never settles.
    """
    after = t_s >= t_switch_s
    amps, ends = cycle_amplitudes(t_s[after], x[after])
    if amps.size == 0:
        raise DataError("no whole cycle after the switch")
    outside = np.flatnonzero(np.abs(amps - final_amplitude_rad) > band * final_amplitude_rad)
    if outside.size == 0:
        return float(max(0.0, ends[0] - t_switch_s))
    if outside[-1] == amps.size - 1:
        raise DataError("the amplitude has not settled by the end of the record")
    return float(ends[outside[-1] + 1] - t_switch_s)


# -- Poincaré–Bendixson --------------------------------------------------------------------------


def _vdot(
    plant: SecondOrderPlant, setting: OscillatorSetting, r: float, phi: NDArray
) -> NDArray[np.float64]:
    """``V̇ = ω² x x' + x' x''`` on the circle ``V = r²/2``, at the phase angles ``phi``."""
    w = setting.omega_rad_s
    x, xd = r * np.cos(phi) / w, r * np.sin(phi)
    f = plant.gain * forcing(x, xd, w, setting.c_cmd, setting.d_cmd)
    xdd = -2.0 * plant.zeta * plant.omega_n_rad_s * xd - plant.omega_n_rad_s**2 * x + f
    return w * w * x * xd + xd * xdd


def equilibria_rad(plant: SecondOrderPlant, setting: OscillatorSetting) -> tuple[float, ...]:
    """Equilibria ``x`` (with ``x' = 0``): ``ωn² x = G d sign(x)``, a pair when d > 0."""
    g_d = plant.gain * setting.d_cmd
    if g_d <= 0.0:
        return ()
    x_eq = g_d / plant.omega_n_rad_s**2
    return (-x_eq, x_eq)


@dataclass(frozen=True, slots=True)
class AnnulusCheck:
    """Outcome of the annulus test ``k1 ≤ V ≤ k2``.

    Attributes:
        exists: the field points in (or is tangent) on both boundaries and no equilibrium lies
            in the annulus: by Poincaré–Bendixson it holds a closed orbit.
        k1, k2: the levels of V tested, (rad/s)².
        inner_min_vdot: least V̇ on the inner boundary (must be ≥ 0).
        outer_max_vdot: largest V̇ on the outer boundary (must be ≤ 0).
        worst_phi_rad: the φ where the failing boundary fails most (NaN when it exists).
    """

    exists: bool
    k1: float
    k2: float
    inner_min_vdot: float
    outer_max_vdot: float
    worst_phi_rad: float


def annulus_check(
    plant: SecondOrderPlant,
    setting: OscillatorSetting,
    k1: float,
    k2: float,
    n_phi: int = 720,
) -> AnnulusCheck:
    """Does ``M = {k1 ≤ V ≤ k2}`` trap the flow? (docs/science.md §1, checked on ``n_phi`` angles.)

    V̇ vanishes wherever ``x' = 0``; tangency there is allowed (a tolerance of 1e-9 V).
    Note that with ``ω ≠ ωn`` the term ``(ω² − ωn²) x x'`` makes V̇ change sign next to
    ``x' = 0`` on *every* circle but the limit cycle, so level sets of V trap the flow only
    for ``ω = ωn`` (d = 0); :func:`trapping_annulus` covers the general case.

    Raises:
        ConfigError: ``0 < k1 < k2`` violated, or ``n_phi`` below 16.
    """
    if not 0.0 < k1 < k2 or n_phi < 16:
        raise ConfigError(f"k1, k2, n_phi = {k1}, {k2}, {n_phi}: need 0 < k1 < k2, n_phi >= 16")
    phi = np.linspace(-math.pi, math.pi, n_phi, endpoint=False)
    inner = _vdot(plant, setting, math.sqrt(2.0 * k1), phi)
    outer = _vdot(plant, setting, math.sqrt(2.0 * k2), phi)
    w = setting.omega_rad_s
    eq_inside = any(k1 <= 0.5 * (w * x) ** 2 <= k2 for x in equilibria_rad(plant, setting))
    inner_ok = inner.min() >= -1e-9 * k1
    outer_ok = outer.max() <= 1e-9 * k2
    exists = bool(inner_ok and outer_ok and not eq_inside)
    if exists:
        worst = math.nan
    elif not outer_ok:
        worst = float(phi[np.argmax(outer)])
    else:
        worst = float(phi[np.argmin(inner)])
    return AnnulusCheck(exists, k1, k2, float(inner.min()), float(outer.max()), worst)


def find_annulus(
    plant: SecondOrderPlant, setting: OscillatorSetting, n_radii: int = 200, n_phi: int = 720
) -> AnnulusCheck:
    """Search radii around ``r* = G c / (2ζωn)`` for the widest trapping annulus of V.

    Inner candidates lie in ``(0, r*)``, outer ones in ``(r*, 3 r*]``; the widest pair that
    passes :func:`annulus_check` is returned, else the check of the pair closest to ``r*``
    (``exists`` False, with the failing φ).
    """
    r_star = steady_radius(plant.gain * setting.c_cmd, plant.zeta, plant.omega_n_rad_s)
    if r_star <= 0.0:
        return AnnulusCheck(False, math.nan, math.nan, math.nan, math.nan, math.nan)
    fractions = np.linspace(0.02, 0.98, n_radii)
    inner = [
        annulus_check(plant, setting, 0.5 * (f * r_star) ** 2, 0.5 * r_star**2, n_phi)
        for f in fractions
    ]
    outer = [
        annulus_check(plant, setting, 0.5 * r_star**2, 0.5 * ((1 + 2 * f) * r_star) ** 2, n_phi)
        for f in fractions[::-1]
    ]
    good_inner = [c for c in inner if c.inner_min_vdot >= -1e-9 * c.k1]
    good_outer = [c for c in outer if c.outer_max_vdot <= 1e-9 * c.k2]
    k1 = good_inner[0].k1 if good_inner else inner[-1].k1
    k2 = good_outer[0].k2 if good_outer else outer[-1].k2
    return annulus_check(plant, setting, k1, k2, n_phi)


def poincare_return(
    plant: SecondOrderPlant,
    setting: OscillatorSetting,
    x0_rad: float,
    dt_s: float = 0.001,
    max_turns: float = 3.0,
) -> tuple[float, float]:
    """One turn of the return map on the section ``{x > 0, x' = 0}``, from ``(x0, 0)``.

    The flow turns clockwise in the (ω x, x') plane (φ̇ ≈ −ω), so the section is crossed where
    ``x'`` falls through zero with ``x > 0``, and the opposite half-axis where it rises
    through zero with ``x < 0``.

    Returns:
        ``(x1, x_half)``: where the orbit comes back to the section, and where it crossed the
        negative half-axis on the way, rad.

    Raises:
        DataError: no return within ``max_turns`` periods of ω.
    """
    g, two_zw, wn2 = plant.gain, 2.0 * plant.zeta * plant.omega_n_rad_s, plant.omega_n_rad_s**2
    w, c, d = setting.omega_rad_s, setting.c_cmd, setting.d_cmd

    def derivative(_t: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
        f = g * float(forcing(s[0], s[1], w, c, d))
        return np.array([s[1], -two_zw * s[1] - wn2 * s[0] + f])

    def crossing(a: NDArray, b: NDArray) -> float:
        return float(a[0] + a[1] / (a[1] - b[1]) * (b[0] - a[0]))

    state = np.array([x0_rad, 0.0])
    x_half = math.nan
    n = round(max_turns * 2.0 * math.pi / w / dt_s)
    for i in range(n):
        new = rk4_step(derivative, i * dt_s, state, dt_s)
        if state[1] < 0.0 <= new[1] and new[0] < 0.0 and math.isnan(x_half):
            x_half = crossing(state, new)
        if i > 2 and state[1] > 0.0 >= new[1] and new[0] > 0.0:
            return crossing(state, new), x_half
        state = new
    raise DataError(f"no return to the section x' = 0 within {max_turns:g} turns")


@dataclass(frozen=True, slots=True)
class TrappingAnnulus:
    """Two turns of the return map that bound a positively invariant annulus.

    Attributes:
        exists: ``P(x_in) > x_in`` and ``P(x_out) < x_out`` and no equilibrium between.
        x_inner_rad, x_outer_rad: where the inner and outer arcs start on the section.
        return_inner_rad, return_outer_rad: where they come back.
    """

    exists: bool
    x_inner_rad: float
    x_outer_rad: float
    return_inner_rad: float
    return_outer_rad: float


def trapping_annulus(
    plant: SecondOrderPlant,
    setting: OscillatorSetting,
    inner: float | None = None,
    outer: float = 1.5,
) -> TrappingAnnulus:
    """Poincaré–Bendixson with trajectory arcs: the general-ω version of the annulus test.

    Start on the section at ``inner`` and ``outer`` times the designed amplitude ``r*/ω``;
    by default ``inner`` lies halfway between the equilibria (``|x| = G d / ωn²`` when
    ``d > 0``, inside the cycle) and the cycle, and at least at one half. An arc that returns
    further out (inner) or further in (outer), closed by the piece of the section it skipped,
    bounds a region no orbit leaves; with the equilibria inside the inner curve (both of its
    axis crossings beyond them) the annulus holds a limit cycle.

    Raises:
        ConfigError: ``0 < inner < 1 < outer`` violated.
    """
    w = setting.omega_rad_s
    a_star = steady_radius(plant.gain * setting.c_cmd, plant.zeta, plant.omega_n_rad_s) / w
    equilibria = equilibria_rad(plant, setting)
    if inner is None:
        eq_fraction = max((abs(x) / a_star for x in equilibria), default=0.0)
        inner = max(0.5, 0.5 * (1.0 + eq_fraction))
    if not 0.0 < inner < 1.0 < outer:
        raise ConfigError(f"inner, outer = {inner}, {outer}: need 0 < inner < 1 < outer")
    x_in, x_out = inner * a_star, outer * a_star
    p_in, half_in = poincare_return(plant, setting, x_in)
    p_out, _ = poincare_return(plant, setting, x_out)
    eq_enclosed = all(x_in > abs(x) and abs(half_in) > abs(x) for x in equilibria)
    exists = p_in > x_in and p_out < x_out and eq_enclosed
    return TrappingAnnulus(bool(exists), x_in, x_out, p_in, p_out)


def gain_from_amplitude(
    c_cmd: float, amplitude_rad: float, omega_rad_s: float, zeta: float, omega_n_rad_s: float
) -> float:
    """The actuation gain G that explains a measured amplitude: ``G c_cmd = 2 ζ ωn A ω`` (24).

    Seed 000 §3 ran c = 2, d = 0 (so ω = ωn) and measured A = 1.33 rad: this gives G ≈ 2.15,
    whose reciprocal is the 0.465 the seed reports as G (it multiplied where eq. 29 divides).
    """
    return 2.0 * zeta * omega_n_rad_s * amplitude_rad * omega_rad_s / c_cmd


# -- identification from a step response ------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepIdentification:
    """ζ, ωn (rad/s) and the final value (rad) of a second-order step response."""

    zeta: float
    omega_n_rad_s: float
    final_value_rad: float
    method: str


def _dominant_period(t: NDArray, y: NDArray) -> float:
    """Period of the strongest spectral line of ``y`` (Hann window, parabolic bin refinement)."""
    spectrum = np.abs(np.fft.rfft((y - y.mean()) * np.hanning(y.size)))
    k = int(np.argmax(spectrum[1:])) + 1
    if 1 <= k < spectrum.size - 1:
        a, b, c = np.log(spectrum[k - 1 : k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2.0 * b + c)
    return float(y.size * (t[1] - t[0]) / k)


def _extrema(t: NDArray, y: NDArray, period_s: float) -> tuple[NDArray, NDArray]:
    """Successive peaks of a decaying oscillation ``y`` (about 0), one per half cycle.

    Half cycles are found on a Savitzky–Golay smoothed copy (window an eighth of the period)
    so measurement noise neither splits nor merges them; each peak is refined by a parabola
    through the raw samples around it. The run stops at the first peak that breaks the
    pattern (same sign as the previous one, spacing off T/2 by more than 30 %) or that is
    within 10 noise standard deviations of its fit (the noise floor): past it the "peaks" are
    noise, and their logarithms would bias the decay rate.
    """
    dt = t[1] - t[0]
    window = max(5, int(period_s / 8.0 / dt) | 1)
    smooth = savgol_filter(y, window, 2) if window < y.size else y
    noise = float(np.std(y - smooth))
    crossings: list[int] = np.flatnonzero(np.sign(smooth[:-1]) != np.sign(smooth[1:])).tolist()
    half_fit = max(2, int(period_s / 16.0 / dt))
    floor = 10.0 * noise / math.sqrt(2 * half_fit + 1)
    times: list[float] = []
    values: list[float] = []
    for a, b in itertools.pairwise(crossings):
        if (b - a) * dt < period_s / 4.0:
            continue  # a noise crossing inside a half cycle
        k = a + 1 + int(np.argmax(np.abs(smooth[a + 1 : b + 1])))
        lo, hi = max(0, k - half_fit), min(y.size, k + half_fit + 1)
        p = np.polyfit(t[lo:hi] - t[k], y[lo:hi], 2)
        tv = float(np.clip(-p[1] / (2.0 * p[0]), t[lo] - t[k], t[hi - 1] - t[k])) if p[0] else 0.0
        value = float(np.polyval(p, tv))
        if values and (
            np.sign(value) == np.sign(values[-1])
            or abs(t[k] + tv - times[-1] - period_s / 2.0) > 0.3 * period_s / 2.0
        ):
            break
        if abs(value) < floor:
            break
        times.append(t[k] + tv)
        values.append(value)
    return np.asarray(times), np.asarray(values)


def identify_log_decrement(
    t_s: NDArray[np.float64], x: NDArray[np.float64], min_peak_fraction: float = 0.2
) -> StepIdentification:
    """ζ and ωn from the logarithmic decrement of successive peaks and the damped period.

    The final value is the mean of the last fifth of the record; ``x − x_final`` peaks once
    per half period. A line through ``ln |peak|`` against time gives the decay rate ``σ = ζ ωn``
    (the peaks above ``min_peak_fraction`` of the first and above the noise floor), the
    peak spacing the damped period ``T_d``; then ``δ = σ T_d``, ``ζ = δ / sqrt(4π² + δ²)``,
    ``ωn = 2π / (T_d sqrt(1 − ζ²))``.

    Raises:
        DataError: fewer than three usable peaks (not an underdamped response).
    """
    t_s, x = np.asarray(t_s, dtype=float), np.asarray(x, dtype=float)
    if t_s.size < 32 or t_s.shape != x.shape:
        raise DataError("a step response needs at least 32 samples of time and position")
    final = float(np.mean(x[-max(1, x.size // 5) :]))
    y = x - final
    times, values = _extrema(t_s, y, _dominant_period(t_s, y))
    if values.size:
        keep = np.abs(values) >= min_peak_fraction * np.abs(values[0])
        times, values = times[keep], values[keep]
    if times.size < 3:
        raise DataError("fewer than three peaks above the noise: no log decrement")
    slope, _ = np.polyfit(times, np.log(np.abs(values)), 1)
    t_d = 2.0 * float(np.mean(np.diff(times)))
    delta = -slope * t_d
    zeta = delta / math.sqrt(4.0 * math.pi**2 + delta**2)
    omega_n = 2.0 * math.pi / (t_d * math.sqrt(1.0 - zeta**2))
    return StepIdentification(float(zeta), float(omega_n), final, "log-decrement")


def step_model(t_s: NDArray, final: float, zeta: float, omega_n: float) -> NDArray[np.float64]:
    """Underdamped second-order step response from rest, settling at ``final``."""
    sigma = zeta * omega_n
    wd = omega_n * math.sqrt(max(1.0 - zeta**2, 1e-12))
    return final * (1.0 - np.exp(-sigma * t_s) * (np.cos(wd * t_s) + sigma / wd * np.sin(wd * t_s)))


def identify_least_squares(
    t_s: NDArray[np.float64], x: NDArray[np.float64], start: StepIdentification | None = None
) -> StepIdentification:
    """ζ, ωn and the final value by a least-squares fit of :func:`step_model`.

    Started from the log decrement (the fit is not convex in ωn), bounded to 0 < ζ < 1.

    Raises:
        DataError: the fit does not converge, or the start cannot be found.
    """
    s0 = start if start is not None else identify_log_decrement(t_s, x)
    fit = least_squares(
        lambda p: step_model(t_s, p[0], p[1], p[2]) - x,
        x0=[s0.final_value_rad, min(max(s0.zeta, 1e-4), 0.99), s0.omega_n_rad_s],
        bounds=([-np.inf, 1e-6, 1e-3], [np.inf, 0.999, 1e3]),
        x_scale="jac",
    )
    if not fit.success:
        raise DataError(f"step-response fit did not converge: {fit.message}")
    final, zeta, omega_n = (float(v) for v in fit.x)
    return StepIdentification(zeta, omega_n, final, "least-squares")
