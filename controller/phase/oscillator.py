"""The phase oscillator of seed 000 (docs/science.md §1): forcing, design, redesign and its simulation.

A second-order plant (a pendulum, or a joint of the human–robot system) is driven by a forcing
that depends only on the phase angle of its own state::

    x'' + 2 ζ ωn x' + ωn² x = G · f(x, x')                             (9, 29)
    φ = atan2(x', ω x),   r = sqrt(x'² + ω² x²)                          (4)
    f = c sin φ + d cos φ = (c x' + d ω x) / r                          (7, 8)

Harmonic balance with ``x = A sin ωt`` gives the design ``c = 2 ζ ωn A ω``,
``d = A (ωn² − ω²)`` (18): the sinusoid is then an *exact* solution, the steady radius is
``r = c / (2 ζ ωn) = A ω`` (24, 25) and a given (c, d) oscillates at eq. (28). The controller
commands ``c / G`` and ``d / G`` so that the actuation chain of gain ``G`` delivers (c, d).

Everything here is in the plant's own units: ``x`` in rad, ``x'`` in rad/s, the forcing and
perturbations in rad/s² (a torque divided by the inertia). Integration is the classical RK4 of
seed 000 (:func:`controller.model.integrators.rk4_step`) at a fixed step, because the perturbation
and the parameter switches are held over a step, as a digital controller does.

The Lyapunov redesign (docs/science.md §1, Khalil §14.2) adds ``v* = −η sat(w / ε)`` with
``w = e x' / r`` and ``e = r − r*``: a bounded term, active only near the limit cycle's
boundary layer, that pushes the radius back to ``r*`` faster than the plant's own damping.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.model.integrators import rk4_step
from controller.phase.seed_values import (  # noqa: F401  (defined apart: the CLI shows them)
    SEED_C_A_NM,
    SEED_D_A_NM,
    SEED_GAIN,
    SEED_OMEGA_N_RAD_S,
    SEED_OMEGA_RAD_S,
    SEED_ZETA,
)

DEFAULT_DT_S = 0.002
"""Integration step of the simulation library, s (ω h ≤ 0.02 for ω ≤ 10 rad/s)."""


def _check(name: str, value: float, low: float, high: float, unit: str = "") -> float:
    """``value`` as a float, or a ConfigError naming ``name`` and the allowed range."""
    v = float(value)
    if not low <= v <= high:  # NaN fails too
        raise ConfigError(f"{name} = {value!r}: allowed range is {low:g}-{high:g}{unit}")
    return v


# -- forcing and design ----------------------------------------------------------------------


def phase_angle(x: ArrayLike, xd: ArrayLike, omega_rad_s: float) -> NDArray[np.float64]:
    """Phase angle ``φ = atan2(x', ω x)`` of eq. (4), rad in (−π, π].

    Through ``atan2`` it is defined everywhere; at the origin it is 0.
    """
    return np.arctan2(np.asarray(xd, dtype=float), omega_rad_s * np.asarray(x, dtype=float))


def radius(x: ArrayLike, xd: ArrayLike, omega_rad_s: float) -> NDArray[np.float64]:
    """Radius ``r = sqrt(x'² + ω² x²)`` of eq. (4), rad/s."""
    return np.hypot(np.asarray(xd, dtype=float), omega_rad_s * np.asarray(x, dtype=float))


def forcing(x: ArrayLike, xd: ArrayLike, omega_rad_s: float, c: float, d: float) -> NDArray:
    """``f = c sin φ + d cos φ`` (eqs. 7, 8), in the units of ``c`` and ``d``.

    Computed through ``atan2`` so it is bounded, ``|f| ≤ sqrt(c² + d²)``, and defined at the
    origin (φ = 0 there, f = d): the oscillator starts by itself from rest.
    """
    phi = phase_angle(x, xd, omega_rad_s)
    return c * np.sin(phi) + d * np.cos(phi)


def _forcing_scalar(x: float, xd: float, omega: float, c: float, d: float) -> float:
    """Scalar :func:`forcing` for the integrator's inner loop (no array overhead)."""
    phi = math.atan2(xd, omega * x)
    return c * math.sin(phi) + d * math.cos(phi)


def design(
    amplitude_rad: float,
    omega_rad_s: float,
    zeta: float = SEED_ZETA,
    omega_n_rad_s: float = SEED_OMEGA_N_RAD_S,
) -> tuple[float, float]:
    """The forcing coefficients that make ``x = A sin ωt`` the limit cycle (eq. 18).

    Returns:
        ``(c, d)`` in rad/s², plant units (divide by the gain for the commands).

    Raises:
        ConfigError: amplitude, frequency, ζ or ωn out of range (the message names it).
    """
    a = _check("amplitude_rad", amplitude_rad, 1e-6, 10.0, " rad")
    w = _check("omega_rad_s", omega_rad_s, 1e-3, 200.0, " rad/s")
    z = _check("zeta", zeta, 1e-6, 5.0)
    wn = _check("omega_n_rad_s", omega_n_rad_s, 1e-3, 200.0, " rad/s")
    return 2.0 * z * wn * a * w, a * (wn * wn - w * w)


def frequency(
    c: float, d: float, zeta: float = SEED_ZETA, omega_n_rad_s: float = SEED_OMEGA_N_RAD_S
) -> float:
    """Oscillation frequency produced by (c, d), eq. (28), rad/s.

    Homogeneous of degree 0 in (c, d): the same for the commands and for the plant's forcing.

    Raises:
        ConfigError: ``c <= 0`` (no energy is injected, there is no oscillation), or ζ, ωn
            out of range.
    """
    if not c > 0.0:
        raise ConfigError(f"c = {c!r}: allowed range is c > 0 (c <= 0 sustains no oscillation)")
    z = _check("zeta", zeta, 1e-6, 5.0)
    wn = _check("omega_n_rad_s", omega_n_rad_s, 1e-3, 200.0, " rad/s")
    return wn * (-d * z + math.sqrt(d * d * z * z + c * c)) / c


def steady_radius(c: float, zeta: float, omega_n_rad_s: float) -> float:
    """Radius of the limit cycle, ``r* = c / (2 ζ ωn)`` (eq. 24), rad/s."""
    return c / (2.0 * zeta * omega_n_rad_s)


def commands(c: float, d: float, gain: float) -> tuple[float, float]:
    """What the controller sends so that the actuation chain of gain G delivers (c, d).

    Raises:
        ConfigError: a gain outside 1e-3-1e3.
    """
    g = _check("gain", gain, 1e-3, 1e3)
    return c / g, d / g


def saturation(s: float) -> float:
    """``sat(s)``: ``s`` clipped to [−1, 1], the smooth sign of the boundary layer."""
    return -1.0 if s < -1.0 else (1.0 if s > 1.0 else s)


def redesign_term(
    x: float, xd: float, omega_rad_s: float, r_target: float, eta: float, epsilon: float
) -> float:
    """Lyapunov redesign ``v* = −η sat(w / ε)``, ``w = (r − r*) x' / r`` (docs/science.md §1).

    ``V = (r − r*)² / 2`` and the input enters through ``x''``, so ``∂V/∂x' = w``; ``−η sign(w)``
    makes ``V̇`` negative whenever the perturbation is below ``η``, and ``sat`` replaces the sign
    inside a boundary layer of width ``ε`` (rad/s) so the command does not chatter.

    Returns:
        The extra forcing, in the units of ``eta`` (0 at the origin).
    """
    r = math.hypot(xd, omega_rad_s * x)
    if r == 0.0 or eta == 0.0:
        return 0.0
    w = (r - r_target) * xd / r
    return -eta * saturation(w / epsilon)


# -- plant, perturbation and parameters ------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SecondOrderPlant:
    """``x'' + 2 ζ ωn x' + ωn² x = G u``: the seed's pendulum (eq. 29 with its *fix*).

    Attributes:
        zeta: damping ratio, 1e-6-5.
        omega_n_rad_s: natural frequency, rad/s, 1e-3-200.
        gain: actuation gain G from command to plant acceleration, 1e-3-1e3 (1 in simulation).
    """

    zeta: float = SEED_ZETA
    omega_n_rad_s: float = SEED_OMEGA_N_RAD_S
    gain: float = 1.0

    def __post_init__(self) -> None:
        _check("zeta", self.zeta, 1e-6, 5.0)
        _check("omega_n_rad_s", self.omega_n_rad_s, 1e-3, 200.0, " rad/s")
        _check("gain", self.gain, 1e-3, 1e3)


@dataclass(frozen=True, slots=True)
class OscillatorSetting:
    """The forcing in force from time ``t_s`` on: commands (c/G, d/G) and the phase's ω.

    Attributes:
        c_cmd: command c/G (the plant receives ``gain · c_cmd``).
        d_cmd: command d/G.
        omega_rad_s: the ω of the phase angle, rad/s, 1e-3-200.
        t_s: when it takes effect, s (0 for the initial setting).
    """

    c_cmd: float
    d_cmd: float
    omega_rad_s: float
    t_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.c_cmd) and math.isfinite(self.d_cmd)):
            raise ConfigError(f"c, d = {self.c_cmd!r}, {self.d_cmd!r}: must be finite numbers")
        _check("omega_rad_s", self.omega_rad_s, 1e-3, 200.0, " rad/s")
        _check("switch_at_s", self.t_s, 0.0, 1e6, " s")

    @classmethod
    def designed(
        cls,
        amplitude_rad: float,
        omega_rad_s: float,
        plant: SecondOrderPlant,
        t_s: float = 0.0,
        assumed_gain: float | None = None,
    ) -> OscillatorSetting:
        """Eq. (18) for ``plant``, divided by the gain the controller assumes.

        Args:
            assumed_gain: the G used for the commands; the plant's own gain by default (a
                different value simulates a mis-identified actuation chain).
        """
        c, d = design(amplitude_rad, omega_rad_s, plant.zeta, plant.omega_n_rad_s)
        c_cmd, d_cmd = commands(c, d, plant.gain if assumed_gain is None else assumed_gain)
        return cls(c_cmd, d_cmd, omega_rad_s, t_s)


@dataclass(frozen=True, slots=True)
class Redesign:
    """The robust term ``v* = −η sat(w/ε)``.

    Attributes:
        eta: bound η on the unmodelled perturbation, rad/s² (plant units), 0-1e3.
        epsilon_rad_s: boundary-layer width ε of ``w``, rad/s, 1e-6-1e3.
    """

    eta: float
    epsilon_rad_s: float = 0.1

    def __post_init__(self) -> None:
        _check("redesign_eta", self.eta, 0.0, 1e3)
        _check("redesign_epsilon_rad_s", self.epsilon_rad_s, 1e-6, 1e3, " rad/s")


@dataclass(frozen=True, slots=True)
class BoundedNoise:
    """A seeded perturbation of the plant's acceleration, held for ``hold_s`` at a time.

    Gaussian of standard deviation ``sigma`` clipped at ``bound_sigmas · sigma``, so it is
    bounded (the redesign needs a bound, ``η ≥ bound``) yet looks like sensor and actuator
    noise. Held for a fixed time (default one 200 Hz control period), not per integration
    step, so its effect does not depend on the step chosen.

    Attributes:
        sigma: standard deviation, rad/s², 0-1e3.
        seed: seed of the generator.
        bound_sigmas: the clipping bound in standard deviations, 0.5-10.
        hold_s: how long each draw is held, s, 1e-5-1.
    """

    sigma: float
    seed: int = 0
    bound_sigmas: float = 3.0
    hold_s: float = 0.005

    def __post_init__(self) -> None:
        _check("noise", self.sigma, 0.0, 1e3, " rad/s²")
        _check("noise_bound_sigmas", self.bound_sigmas, 0.5, 10.0)
        _check("noise_hold_s", self.hold_s, 1e-5, 1.0, " s")

    @property
    def bound(self) -> float:
        """The largest perturbation ever applied, rad/s²."""
        return self.bound_sigmas * self.sigma

    def draw(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The perturbation at each time of ``t_s`` (s, from 0), the same for the same seed."""
        hold = np.floor(np.asarray(t_s) / self.hold_s + 1e-9).astype(int)
        rng = np.random.default_rng(self.seed)
        values = np.clip(rng.normal(0.0, self.sigma, hold[-1] + 1), -self.bound, self.bound)
        return values[hold]


@dataclass(frozen=True, slots=True, eq=False)
class OscillatorRun:
    """A simulated run, one sample per integration step (the state *before* each step).

    Attributes:
        t_s, x_rad, xd_rad_s: time, position and velocity, shape ``(n,)``.
        force: the forcing the plant received (``G u`` incl. the redesign), rad/s², ``(n,)``.
        omega_rad_s: the ω of the phase angle in force at each sample, ``(n,)``.
        settings: the initial setting and each switch, in order.
        switch_index: the sample at which each switch took effect (one per switch).
    """

    t_s: NDArray[np.float64]
    x_rad: NDArray[np.float64]
    xd_rad_s: NDArray[np.float64]
    force: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    settings: tuple[OscillatorSetting, ...]
    switch_index: tuple[int, ...]

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    def segment(self, k: int) -> slice:
        """Samples during which setting ``k`` was in force."""
        starts = (0, *self.switch_index)
        stop = starts[k + 1] if k + 1 < len(starts) else self.t_s.size
        return slice(starts[k], stop)


ProgressCallback = Callable[[int, int], None]


def simulate_oscillator(
    plant: SecondOrderPlant,
    settings: Sequence[OscillatorSetting],
    duration_s: float,
    dt_s: float = DEFAULT_DT_S,
    x0: tuple[float, float] = (0.0, 0.0),
    noise: BoundedNoise | None = None,
    redesign: Redesign | None = None,
    progress: ProgressCallback | None = None,
) -> OscillatorRun:
    """Integrate the plant under the phase forcing, with switches, noise and the redesign.

    ``x'' = −2ζωn x' − ωn² x + G (c_cmd sin φ + d_cmd cos φ) + v* + p``, where ``p`` is the
    held perturbation and ``v*`` the redesign around ``r* = G c_cmd / (2 ζ ωn)``.

    Args:
        settings: the initial setting (``t_s = 0``) then the switches in time order.
        duration_s: simulated time, s, 0.1-3600.
        dt_s: fixed RK4 step, s, 1e-5-0.05; switch times are rounded to it.
        x0: initial (x rad, x' rad/s); the seed starts at the origin.
        progress: called as ``progress(done_steps, total_steps)`` about 100 times.

    Raises:
        ConfigError: no settings, a first setting not at t = 0, switches out of order or after
            the end, or duration / step out of range.
    """
    duration = _check("duration_s", duration_s, 0.1, 3600.0, " s")
    dt = _check("dt_s", dt_s, 1e-5, 0.05, " s")
    if not settings or settings[0].t_s != 0.0:
        raise ConfigError("settings: the first setting must take effect at t_s = 0")
    n = round(duration / dt)
    starts = [round(s.t_s / dt) for s in settings]
    if any(b <= a for a, b in itertools.pairwise(starts)) or starts[-1] >= n:
        raise ConfigError(
            f"switch_at_s: switches must be in time order and within 0-{duration:g} s"
        )
    g, two_zw, wn2 = plant.gain, 2.0 * plant.zeta * plant.omega_n_rad_s, plant.omega_n_rad_s**2
    t = np.arange(n, dtype=np.float64) * dt
    perturbation = noise.draw(t) if noise is not None and noise.sigma > 0.0 else np.zeros(n)
    eta = redesign.eta if redesign is not None else 0.0
    eps = redesign.epsilon_rad_s if redesign is not None else 1.0
    out_x, out_xd, out_f, out_w = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    state = np.array(x0, dtype=float)
    p_held = 0.0  # the closures read the current values of these loop variables
    k_setting = 0
    c_cmd, d_cmd, omega = settings[0].c_cmd, settings[0].d_cmd, settings[0].omega_rad_s
    r_target = g * c_cmd / two_zw

    def force(x: float, xd: float) -> float:
        f = g * _forcing_scalar(x, xd, omega, c_cmd, d_cmd)
        return f + redesign_term(x, xd, omega, r_target, eta, eps) if eta > 0.0 else f

    def derivative(_t: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
        x, xd = s[0], s[1]
        return np.array([xd, -two_zw * xd - wn2 * x + force(x, xd) + p_held])

    report_every = max(1, n // 100)
    for i in range(n):
        if k_setting + 1 < len(settings) and i == starts[k_setting + 1]:
            k_setting += 1
            s = settings[k_setting]
            c_cmd, d_cmd, omega = s.c_cmd, s.d_cmd, s.omega_rad_s
            r_target = g * c_cmd / two_zw
        p_held = float(perturbation[i])
        out_x[i], out_xd[i], out_w[i] = state[0], state[1], omega
        out_f[i] = force(state[0], state[1])
        state = rk4_step(derivative, t[i], state, dt)
        if progress is not None and (i + 1) % report_every == 0:
            progress(i + 1, n)
    return OscillatorRun(t, out_x, out_xd, out_f, out_w, tuple(settings), tuple(starts[1:]))


def simulate_step_response(
    plant: SecondOrderPlant,
    step_input: float,
    duration_s: float,
    dt_s: float = DEFAULT_DT_S,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Response of the plant at rest to a step command ``u = step_input`` at t = 0.

    The recording from which seed 000 identified ζ and ωn; it settles at ``G u / ωn²``.

    Returns:
        ``(t_s, x_rad)``, one sample per step.
    """
    n = round(_check("duration_s", duration_s, 0.1, 3600.0, " s") / dt_s)
    g_u = plant.gain * step_input
    two_zw, wn2 = 2.0 * plant.zeta * plant.omega_n_rad_s, plant.omega_n_rad_s**2

    def derivative(_t: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.array([s[1], g_u - two_zw * s[1] - wn2 * s[0]])

    x = np.empty(n)
    state = np.zeros(2)
    for i in range(n):
        x[i] = state[0]
        state = rk4_step(derivative, i * dt_s, state, dt_s)
    return np.arange(n, dtype=np.float64) * dt_s, x


# -- the Duffing oscillator (eq. 2) -----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DuffingParameters:
    """``x'' + γ x' + a x + β x³ = δ cos(ω t)`` (seed 000 eq. 2), the seed's test bench.

    Attributes:
        gamma: damping, 1/s. a: linear stiffness, 1/s². beta: cubic stiffness, 1/(rad² s²).
        delta: forcing amplitude, rad/s². omega_rad_s: forcing frequency, rad/s.
    """

    gamma: float = 0.3
    a: float = -1.0
    beta: float = 1.0
    delta: float = 0.5
    omega_rad_s: float = 1.2

    def __post_init__(self) -> None:
        for name in ("gamma", "a", "beta", "delta", "omega_rad_s"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"duffing.{name} = {getattr(self, name)!r}: must be finite")
        _check("duffing.gamma", self.gamma, 0.0, 1e3)

    def derivative(self, t: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Right-hand side for ``rk4_step`` and ``solve_ivp``: ``s = [x, x']``."""
        x, xd = s[0], s[1]
        acc = self.delta * math.cos(self.omega_rad_s * t) - self.gamma * xd - self.a * x
        return np.array([xd, acc - self.beta * x**3])


def simulate_duffing(
    params: DuffingParameters,
    duration_s: float,
    dt_s: float = 0.01,
    x0: tuple[float, float] = (1.0, 0.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Integrate the Duffing oscillator with the seed's RK4.

    Returns:
        ``(t_s, states)`` with ``states`` of shape ``(n + 1, 2)`` (initial state included).
    """
    n = round(_check("duration_s", duration_s, 0.01, 1e5, " s") / dt_s)
    states = np.empty((n + 1, 2))
    states[0] = x0
    for i in range(n):
        states[i + 1] = rk4_step(params.derivative, i * dt_s, states[i], dt_s)
    return np.arange(n + 1, dtype=np.float64) * dt_s, states
