"""Phase-based hip assistance (seed 000 §2.3.4, §3.5, eqs. 30–36; docs/science.md §1).

The assistance torque is the oscillator's forcing applied to the hip::

    τ_a = c_a sin φ + d_a cos φ = (c_a θ' + d_a ω θ̃) / sqrt(θ'² + ω² θ̃²)       (34, 36)

with θ̃ the hip angle about its centre and ω the walking frequency. It needs no learning and
is always at the user's own frequency: φ is read off the leg itself, and ``|τ_a|`` never
exceeds ``sqrt(c_a² + d_a²)``. Two uses:

* :func:`hip_assistance`: the seed's offline study. The normal-gait hip angle of eq. (30)
  (Fourier fit of Winter's data, 1 s cycle) must be produced by a torque ``E_hip``: by the
  identified pendulum model of eq. (35) (``"model"``, the default) or Winter's own torque of
  eq. (31) (``"fourier"``). With assistance the human supplies ``E_hip − τ_a``; the result
  gives peak and RMS of both (seed Fig. 13).
* :class:`OscillatorController`: the ``oscillator`` controller kind of the simulator and the
  live loop, assisting the hip with the same law on the measured hip angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.control.base import BaseController
from controller.errors import ConfigError
from controller.model.gait import DEFAULT_DATASET, ReferenceSample, load_normative_cycle
from controller.phase.oscillator import (
    SEED_C_A_NM,
    SEED_D_A_NM,
    SEED_OMEGA_RAD_S,
    forcing,
    redesign_term,
)
from controller.types import JointState

# eq. (30): θ(t) = θ0 + Σ a_k sin(2π k t + p_k), rad
_THETA0_RAD = 0.12268
_THETA_HARMONICS = ((1, 0.3675, 2.03), (2, 0.04, 4.76), (3, 0.02, 0.24))
# eq. (31): E(t) = E0 + Σ b_k cos(2π k t + q_k), N m
_E0_NM = 2.194
_E_HARMONICS = ((1, 21.67, 0.2703), (2, 2.174, 1.2092), (3, 4.368, 0.8343))
# eq. (35): E_hip = I θ'' − B θ' + K sin θ − g  (the seed's signs)
_MODEL_INERTIA, _MODEL_DAMPING, _MODEL_GRAVITY, _MODEL_OFFSET = 1.4048, 3.6208, 191.32, 13.0

TORQUE_SOURCES = ("model", "fourier")


def hip_trajectory(t_s: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Eq. (30) and its analytic derivatives: (θ rad, θ' rad/s, θ'' rad/s²) at ``t_s``."""
    t = np.asarray(t_s, dtype=float)
    theta = np.full_like(t, _THETA0_RAD)
    rate, acc = np.zeros_like(t), np.zeros_like(t)
    for k, a, p in _THETA_HARMONICS:
        w = 2.0 * math.pi * k
        theta += a * np.sin(w * t + p)
        rate += a * w * np.cos(w * t + p)
        acc -= a * w * w * np.sin(w * t + p)
    return theta, rate, acc


def hip_torque_fourier_nm(t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (31): Winter's normal-gait hip torque, N m."""
    t = np.asarray(t_s, dtype=float)
    out = np.full_like(t, _E0_NM)
    for k, b, q in _E_HARMONICS:
        out += b * np.cos(2.0 * math.pi * k * t + q)
    return out


def hip_torque_model_nm(theta: NDArray, rate: NDArray, acc: NDArray) -> NDArray[np.float64]:
    """Eq. (35): the identified pendulum model, ``1.4048 θ'' − 3.6208 θ' + 191.32 sin θ − 13``."""
    return (
        _MODEL_INERTIA * acc - _MODEL_DAMPING * rate + _MODEL_GRAVITY * np.sin(theta)
    ) - _MODEL_OFFSET


def _peak_rms(x: NDArray[np.float64]) -> dict[str, float]:
    return {"peak_nm": float(np.max(np.abs(x))), "rms_nm": float(np.sqrt(np.mean(x * x)))}


@dataclass(frozen=True, slots=True, eq=False)
class HipAssistResult:
    """One gait cycle of the seed's hip study, sampled uniformly.

    Attributes:
        t_s: time in the 1 s cycle. theta_rad, rate_rad_s: eq. (30) and its derivative.
        assist_nm: the phase-based assistance τ_a. without_nm: the human torque E_hip alone.
        with_nm: the human torque with assistance, ``E_hip − τ_a``.
    """

    t_s: NDArray[np.float64]
    theta_rad: NDArray[np.float64]
    rate_rad_s: NDArray[np.float64]
    assist_nm: NDArray[np.float64]
    without_nm: NDArray[np.float64]
    with_nm: NDArray[np.float64]

    def summary(self) -> dict[str, dict[str, float]]:
        """Peak (max |·|) and RMS of the human torque, without and with assistance."""
        return {"without": _peak_rms(self.without_nm), "with": _peak_rms(self.with_nm)}


def _check(name: str, value: float, low: float, high: float, unit: str) -> float:
    v = float(value)
    if not low <= v <= high:  # NaN fails too
        raise ConfigError(f"{name} = {value!r}: allowed range is {low:g} to {high:g}{unit}")
    return v


def hip_assistance(
    c_a_nm: float = SEED_C_A_NM,
    d_a_nm: float = SEED_D_A_NM,
    omega_rad_s: float = SEED_OMEGA_RAD_S,
    centered: bool = True,
    torque: str = "model",
    samples: int = 1000,
) -> HipAssistResult:
    """Human hip torque over the normal-gait cycle, with and without phase-based assistance.

    Args:
        c_a_nm, d_a_nm: the assistance's sine and cosine components, N m (−100 to 100).
        omega_rad_s: ω of the phase angle, rad/s (2π: the 1 s cycle of eq. 30).
        centered: use θ̃ = θ − mean θ (docs/science.md §1) rather than θ itself (the seed's eq. 36).
        torque: ``"model"`` (eq. 35 along eq. 30) or ``"fourier"`` (eq. 31).
        samples: samples over the cycle, 100-100000.

    Raises:
        ConfigError: a parameter out of range or an unknown torque source.
    """
    c_a = _check("c_a_nm", c_a_nm, -100.0, 100.0, " N m")
    d_a = _check("d_a_nm", d_a_nm, -100.0, 100.0, " N m")
    omega = _check("omega_rad_s", omega_rad_s, 0.5, 30.0, " rad/s")
    if torque not in TORQUE_SOURCES:
        raise ConfigError(f"torque = {torque!r}: allowed values are {', '.join(TORQUE_SOURCES)}")
    if not 100 <= samples <= 100_000:
        raise ConfigError(f"samples = {samples}: allowed range is 100 to 100000")
    t = np.arange(samples) / samples
    theta, rate, acc = hip_trajectory(t)
    human = hip_torque_model_nm(theta, rate, acc) if torque == "model" else hip_torque_fourier_nm(t)
    about = theta - np.mean(theta) if centered else theta
    assist = forcing(about, rate, omega, c_a, d_a)
    return HipAssistResult(t, theta, rate, assist, human, human - assist)


# -- the live controller ---------------------------------------------------------------------


class OscillatorController(BaseController):
    """Hip assistance from the phase forcing: the ``oscillator`` controller kind.

    ``τ_hip = c_a sin φ + d_a cos φ (+ v*)`` with ``φ = atan2(θ', ω θ̃)`` on the *measured*
    clinical hip angle (model ``θ_H + π/2``) about its centre; knee and ankle get no torque.
    ω is the walking frequency: ``omega_rad_s`` when given, else read from the reference's
    phase rate (2π Δphase / Δt between ticks), i.e. the cadence the gait is timed at.

    The optional Lyapunov redesign (``redesign_eta_nm > 0``) adds ``v* = −η sat(w/ε)`` that
    pulls the orbit's radius toward the radius the reference gait has at this phase,
    ``r* = sqrt(θ'_ref² + ω² θ̃_ref²)`` (the seed's constant ``r* = Aω`` generalised to the
    non-circular gait orbit).

    Args:
        c_a_nm: sine (velocity) component, N m, −100 to 100 (seed 000 §3.5: 0.1144).
        d_a_nm: cosine (position) component, N m, −100 to 100 (seed: 9.0665).
        omega_rad_s: fixed ω, rad/s, 0.5 to 30; None to follow the reference's cadence.
        hip_center_deg: centre of θ̃, clinical degrees, −60 to 90; None for the mean hip
            angle of the default normative dataset.
        redesign_eta_nm: η of the redesign, N m, 0 to 100 (0: off).
        redesign_epsilon_rad_s: its boundary layer ε, rad/s, 0.001 to 100.

    Raises:
        ConfigError: a parameter out of range (the message names ``controller.<param>``).
    """

    kind = "oscillator"
    acts_on: tuple[str, ...] = ("hip",)
    """The joints it can drive: an exoskeleton without an active hip is refused
    (:func:`controller.control.base.check_controller_acts`)."""

    def __init__(
        self,
        c_a_nm: float = SEED_C_A_NM,
        d_a_nm: float = SEED_D_A_NM,
        omega_rad_s: float | None = None,
        hip_center_deg: float | None = None,
        redesign_eta_nm: float = 0.0,
        redesign_epsilon_rad_s: float = 0.1,
    ) -> None:
        self._c = _check("controller.c_a_nm", c_a_nm, -100.0, 100.0, " N m")
        self._d = _check("controller.d_a_nm", d_a_nm, -100.0, 100.0, " N m")
        self._omega_fixed = (
            None
            if omega_rad_s is None
            else _check("controller.omega_rad_s", omega_rad_s, 0.5, 30.0, " rad/s")
        )
        cycle = load_normative_cycle(DEFAULT_DATASET)
        center_deg = (
            float(np.mean(cycle.angles_deg[:, 0]))
            if hip_center_deg is None
            else _check("controller.hip_center_deg", hip_center_deg, -60.0, 90.0, " deg")
        )
        self._center_rad = math.radians(center_deg)
        self._omega_prior = 2.0 * math.pi / cycle.stride_time_s  # until the cadence is read
        self._eta = _check("controller.redesign_eta_nm", redesign_eta_nm, 0.0, 100.0, " N m")
        self._eps = _check(
            "controller.redesign_epsilon_rad_s", redesign_epsilon_rad_s, 1e-3, 100.0, " rad/s"
        )
        self.reset()

    def reset(self) -> None:
        """Forget the cadence read so far."""
        self._omega = self._omega_fixed or self._omega_prior
        self._prev_phase: float | None = None

    @property
    def omega_rad_s(self) -> float:
        """The ω in use, rad/s."""
        return self._omega

    def step(
        self, state: JointState, reference: ReferenceSample, dt_s: float
    ) -> NDArray[np.float64]:
        if self._omega_fixed is None and self._prev_phase is not None:
            advance = reference.phase - self._prev_phase
            if 0.0 < advance < 0.1 and dt_s > 0.0:  # not across a step boundary
                self._omega = 2.0 * math.pi * advance / dt_s
        self._prev_phase = reference.phase
        w = self._omega
        about = float(state.q_rad[0]) + 0.5 * math.pi - self._center_rad
        rate = float(state.qd_rad_s[0])
        tau = float(forcing(about, rate, w, self._c, self._d))
        if self._eta > 0.0:
            ref_about = float(reference.q_rad[0]) + 0.5 * math.pi - self._center_rad
            r_ref = math.hypot(float(reference.qd_rad_s[0]), w * ref_about)
            tau += redesign_term(about, rate, w, r_ref, self._eta, self._eps)
        return np.array([tau, 0.0, 0.0])
