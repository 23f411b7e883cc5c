"""The phase oscillator of seed 000: forcing, design, simulation, switches, noise, redesign."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.errors import ConfigError
from controller.phase.oscillator import (
    SEED_OMEGA_N_RAD_S,
    SEED_ZETA,
    BoundedNoise,
    DuffingParameters,
    OscillatorSetting,
    Redesign,
    SecondOrderPlant,
    commands,
    design,
    forcing,
    frequency,
    phase_angle,
    radius,
    redesign_term,
    simulate_duffing,
    simulate_oscillator,
    steady_radius,
)
from controller.phase.oscillator_analysis import measure_cycles, radial_spread

SEED_PLANT = SecondOrderPlant(SEED_ZETA, SEED_OMEGA_N_RAD_S)
SEED_TOLERANCE = 0.005  # the done-when: within 0.5 % (the seed's hardware: 1.6-13.7 %)


def test_forcing_is_the_atan2_form_bounded_and_defined_at_the_origin(rng) -> None:
    x, xd = rng.normal(0, 1, 500), rng.normal(0, 5, 500)
    w, c, d = 5.0, 1.3, -0.7
    r = radius(x, xd, w)
    assert np.allclose(forcing(x, xd, w, c, d), (c * xd + d * w * x) / r)  # eq. (8)
    phi = phase_angle(x, xd, w)
    assert np.allclose(r * np.cos(phi), w * x) and np.allclose(r * np.sin(phi), xd)  # eq. (19)
    assert np.all(np.abs(forcing(x, xd, w, c, d)) <= math.hypot(c, d) + 1e-12)
    assert float(forcing(0.0, 0.0, w, c, d)) == d  # φ = 0 at the origin: finite, starts itself


def test_design_and_frequency_are_inverse_and_match_the_seed_numbers() -> None:
    c, d = design(1.0, 5.0, SEED_ZETA, SEED_OMEGA_N_RAD_S)
    assert c == pytest.approx(2 * SEED_ZETA * SEED_OMEGA_N_RAD_S * 5.0)
    assert d == pytest.approx(SEED_OMEGA_N_RAD_S**2 - 25.0)
    for amplitude, omega in ((1.0, 5.0), (1.0, 6.0), (1.2, 5.0), (0.3, 2.0), (2.0, 9.0)):
        c, d = design(amplitude, omega)
        assert frequency(c, d) == pytest.approx(omega, rel=1e-12)  # eq. (28) inverts eq. (18)
        assert steady_radius(c, SEED_ZETA, SEED_OMEGA_N_RAD_S) == pytest.approx(amplitude * omega)
    # The seed's redesign run (c = 1.849, d = -0.6625) oscillates at 5 rad/s by eq. (28).
    assert frequency(1.849, -0.6625) == pytest.approx(5.0, abs=0.005)
    # Eq. (28) is homogeneous of degree 0: commands c/G, d/G give the same frequency.
    c1, d1 = commands(*design(1.0, 5.0), gain=0.465)
    assert frequency(c1, d1) == pytest.approx(5.0)


def test_design_rejects_impossible_values_naming_the_field() -> None:
    with pytest.raises(ConfigError, match=r"amplitude_rad = -1.*allowed range"):
        design(-1.0, 5.0)
    with pytest.raises(ConfigError, match="omega_rad_s"):
        design(1.0, 0.0)
    with pytest.raises(ConfigError, match="c > 0"):
        frequency(0.0, 1.0)
    with pytest.raises(ConfigError, match="gain"):
        SecondOrderPlant(gain=0.0)
    with pytest.raises(ConfigError, match="switch_at_s"):
        simulate_oscillator(
            SEED_PLANT,
            [OscillatorSetting(1.0, 0.0, 5.0), OscillatorSetting(1.0, 0.0, 5.0, t_s=20.0)],
            duration_s=10.0,
        )


def test_the_designed_sinusoid_is_an_exact_solution() -> None:
    """Oracle: started on x = A sin ωt, the RK4 run stays on it (harmonic balance is exact)."""
    amplitude, omega = 0.8, 4.0
    setting = OscillatorSetting.designed(amplitude, omega, SEED_PLANT)
    run = simulate_oscillator(SEED_PLANT, [setting], 10.0, x0=(0.0, amplitude * omega))
    exact = amplitude * np.sin(omega * run.t_s)
    assert np.max(np.abs(run.x_rad - exact)) < 1e-6


@pytest.mark.parametrize(
    ("name", "first", "second"),
    [
        ("validation", (1.0, 5.0), None),
        ("frequency change", (1.0, 6.0), (1.0, 5.0)),
        ("amplitude change", (1.2, 5.0), (0.8, 5.0)),
    ],
)
def test_the_seeds_three_tests_reach_amplitude_and_frequency_within_half_a_percent(
    name: str, first: tuple[float, float], second: tuple[float, float] | None
) -> None:
    """Seed 000 §3 table (docs/science.md §1), ζ = 0.06782, ωn = 4.882, from rest, 60 s per setting."""
    settings = [OscillatorSetting.designed(*first, SEED_PLANT)]
    if second is not None:
        settings.append(OscillatorSetting.designed(*second, SEED_PLANT, t_s=60.0))
    run = simulate_oscillator(SEED_PLANT, settings, 60.0 * len(settings))
    for k, (amplitude, omega) in enumerate([first] + ([second] if second else [])):
        seg = run.segment(k)
        m = measure_cycles(run.t_s[seg], run.x_rad[seg], cycles=10)
        assert m.amplitude_rad == pytest.approx(amplitude, rel=SEED_TOLERANCE), name
        assert m.omega_rad_s == pytest.approx(omega, rel=SEED_TOLERANCE), name


def test_the_actuation_gain_is_compensated_and_a_wrong_gain_scales_the_amplitude() -> None:
    plant = SecondOrderPlant(SEED_ZETA, SEED_OMEGA_N_RAD_S, gain=2.15)
    right = OscillatorSetting.designed(1.0, 5.0, plant)
    assert right.c_cmd == pytest.approx(design(1.0, 5.0)[0] / 2.15)
    wrong = OscillatorSetting.designed(1.0, 5.0, plant, assumed_gain=1.0)  # G forgotten
    m_right = measure_cycles(*_xt(simulate_oscillator(plant, [right], 60.0)))
    m_wrong = measure_cycles(*_xt(simulate_oscillator(plant, [wrong], 60.0)))
    assert m_right.amplitude_rad == pytest.approx(1.0, rel=SEED_TOLERANCE)
    # With G c and G d applied, eq. (28) keeps ω and eq. (24) scales the radius by G.
    assert m_wrong.omega_rad_s == pytest.approx(5.0, rel=SEED_TOLERANCE)
    assert m_wrong.amplitude_rad == pytest.approx(2.15, rel=SEED_TOLERANCE)


def _xt(run):
    return run.t_s, run.x_rad


def test_noise_is_seeded_bounded_and_held() -> None:
    noise = BoundedNoise(sigma=2.0, seed=7, hold_s=0.01)
    t = np.arange(0.0, 50.0, 0.002)
    p = noise.draw(t)
    assert np.array_equal(p, BoundedNoise(sigma=2.0, seed=7, hold_s=0.01).draw(t))
    assert not np.array_equal(p, BoundedNoise(sigma=2.0, seed=8, hold_s=0.01).draw(t))
    assert np.max(np.abs(p)) <= noise.bound == pytest.approx(6.0)
    assert np.std(p) == pytest.approx(2.0, rel=0.05)  # clipping at 3σ removes 0.3 %
    assert np.all(p[:5] == p[0])  # five 2 ms samples in one 10 ms hold


def test_redesign_term_pushes_the_radius_back_and_is_bounded() -> None:
    w, r_star, eta, eps = 5.0, 2.0, 3.0, 0.1
    for phi in np.linspace(-3.0, 3.0, 25):
        for r in (1.5, 2.5):
            x, xd = r * math.cos(phi) / w, r * math.sin(phi)
            v = redesign_term(x, xd, w, r_star, eta, eps)
            assert abs(v) <= eta
            # ṙ gains x' v / r: it must have the sign of r* − r (or vanish at x' = 0).
            assert xd * v / r * (r_star - r) >= 0.0
    assert redesign_term(0.0, 0.0, w, r_star, eta, eps) == 0.0


def test_redesign_at_least_halves_the_radial_spread_under_the_same_noise() -> None:
    """Seed 000 §3.4: c = 1.849, d = -0.6625, ω = 5 rad/s, 90 s from (0, 0); seed 0.08 -> 0.04.

    σ = 1.5 rad/s² (held 5 ms) gives about the seed's 0.08 rad without the redesign; the
    redesign uses η = the noise bound 3σ and ε = 0.1 rad/s.
    """
    setting = OscillatorSetting(1.849, -0.6625, 5.0)
    noise = BoundedNoise(sigma=1.5, seed=1)
    spreads = []
    for redesign in (None, Redesign(eta=noise.bound)):
        run = simulate_oscillator(SEED_PLANT, [setting], 90.0, noise=noise, redesign=redesign)
        steady = run.t_s >= 45.0
        spreads.append(radial_spread(run.x_rad[steady], run.xd_rad_s[steady], 5.0))
    without, with_redesign = spreads
    assert 0.04 < without < 0.16  # the seed's order of magnitude (0.08 rad)
    assert with_redesign <= 0.5 * without


def test_duffing_rk4_agrees_with_solve_ivp() -> None:
    params = DuffingParameters()
    t, states = simulate_duffing(params, 20.0, dt_s=0.01)
    ref = solve_ivp(params.derivative, (0.0, 20.0), [1.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(states[:, 0] - ref.y[0])) < 1e-6
    # Undriven and undamped, the Duffing energy is conserved by the integrator.
    free = DuffingParameters(gamma=0.0, a=1.0, beta=0.5, delta=0.0)
    _, s = simulate_duffing(free, 10.0, dt_s=0.005, x0=(0.7, 0.0))
    energy = 0.5 * s[:, 1] ** 2 + 0.5 * s[:, 0] ** 2 + 0.125 * s[:, 0] ** 4
    assert np.ptp(energy) < 1e-9
