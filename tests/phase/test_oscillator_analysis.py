"""Analysis of the oscillator: cycle measures, settling, spread, Poincaré–Bendixson, ζ/ωn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError, DataError
from controller.phase.oscillator import (
    SEED_GAIN,
    SEED_OMEGA_N_RAD_S,
    SEED_ZETA,
    OscillatorSetting,
    SecondOrderPlant,
    simulate_oscillator,
    simulate_step_response,
)
from controller.phase.oscillator_analysis import (
    annulus_check,
    equilibria_rad,
    find_annulus,
    gain_from_amplitude,
    identify_least_squares,
    identify_log_decrement,
    measure_cycles,
    radial_spread,
    settling_time,
    step_model,
    trapping_annulus,
)

SEED_PLANT = SecondOrderPlant(SEED_ZETA, SEED_OMEGA_N_RAD_S)


def test_measure_cycles_on_an_analytic_sinusoid() -> None:
    t = np.arange(0.0, 30.0, 0.005)
    x = 0.37 * np.sin(4.3 * t + 0.4) + 0.05  # offset removed by the window mean
    m = measure_cycles(t, x, cycles=10)
    assert m.amplitude_rad == pytest.approx(0.37, rel=1e-4)
    assert m.omega_rad_s == pytest.approx(4.3, rel=1e-5)
    with pytest.raises(DataError, match="cycle"):
        measure_cycles(t[:400], x[:400], cycles=10)
    with pytest.raises(ConfigError, match="cycles"):
        measure_cycles(t, x, cycles=0)


def test_settling_after_an_amplitude_switch_follows_the_radial_time_constant() -> None:
    """Oracle: at fixed ω the radius obeys ṙ = c − 2ζωn r (eq. 22a, with its fix): the gap to
    the new amplitude decays as exp(−ζ ωn t), so the 2 % band is reached after
    ln(|ΔA| / (0.02 A2)) / (ζ ωn)."""
    first = OscillatorSetting.designed(1.2, 5.0, SEED_PLANT)
    second = OscillatorSetting.designed(0.8, 5.0, SEED_PLANT, t_s=40.0)
    run = simulate_oscillator(SEED_PLANT, [first, second], 80.0)
    settle = settling_time(run.t_s, run.x_rad, 40.0, final_amplitude_rad=0.8)
    expected = math.log(0.4 / (0.02 * 0.8)) / (SEED_ZETA * SEED_OMEGA_N_RAD_S)
    assert settle == pytest.approx(expected, abs=2 * math.pi / 5.0)  # within one cycle
    with pytest.raises(DataError, match="not settled"):
        settling_time(run.t_s[:22500], run.x_rad[:22500], 40.0, final_amplitude_rad=0.8)


def test_radial_spread_is_zero_on_the_limit_cycle_and_grows_with_a_ripple(rng) -> None:
    t = np.arange(0.0, 20.0, 0.002)
    x, xd = np.sin(5.0 * t), 5.0 * np.cos(5.0 * t)
    assert radial_spread(x, xd, 5.0) == pytest.approx(0.0, abs=1e-12)
    wobble = 1.0 + 0.05 * np.sin(0.7 * t)  # amplitude 0.95 .. 1.05
    spread = radial_spread(wobble * x, wobble * xd, 5.0)
    assert spread == pytest.approx(0.1, rel=0.05)  # 95 % of a 0.1 rad band


def test_annulus_of_v_exists_at_omega_n_and_fails_honestly_elsewhere() -> None:
    """docs/science.md §1's V = (ω² x² + x'²)/2 on a grid of φ.

    ω = ωn (d = 0): V̇ = r sin²φ (c − 2ζωn r), so every annulus around r* traps the flow.
    ω ≠ ωn: V̇ has the term (ω² − ωn²) x x' that changes sign next to x' = 0 on every circle
    but the limit cycle, so no V-annulus exists; the trajectory-arc annulus does.
    """
    at_wn = OscillatorSetting.designed(1.0, SEED_OMEGA_N_RAD_S, SEED_PLANT)
    r_star = SEED_OMEGA_N_RAD_S  # A ω with A = 1
    inside, outside = 0.5 * (0.5 * r_star) ** 2, 0.5 * (1.5 * r_star) ** 2
    assert annulus_check(SEED_PLANT, at_wn, inside, outside).exists
    assert find_annulus(SEED_PLANT, at_wn).exists
    # Both boundaries on the same side of r* cannot trap an orbit.
    above = annulus_check(SEED_PLANT, at_wn, 0.5 * (1.1 * r_star) ** 2, outside)
    assert not above.exists and above.inner_min_vdot < 0.0

    seed_validation = OscillatorSetting.designed(1.0, 5.0, SEED_PLANT)
    check = find_annulus(SEED_PLANT, seed_validation)
    assert not check.exists
    assert min(abs(check.worst_phi_rad), math.pi - abs(check.worst_phi_rad)) < 0.5  # near x' = 0
    for amplitude, omega in ((1.0, 5.0), (1.0, 6.0), (1.2, 5.0), (0.8, 4.0)):
        trap = trapping_annulus(
            SEED_PLANT, OscillatorSetting.designed(amplitude, omega, SEED_PLANT)
        )
        assert trap.exists
        assert trap.x_inner_rad < trap.return_inner_rad < amplitude < trap.return_outer_rad


def test_equilibria_appear_only_below_omega_n() -> None:
    slow = OscillatorSetting.designed(1.0, 3.0, SEED_PLANT)  # d > 0
    eq = equilibria_rad(SEED_PLANT, slow)
    assert len(eq) == 2 and eq[1] == pytest.approx(slow.d_cmd / SEED_OMEGA_N_RAD_S**2)
    assert equilibria_rad(SEED_PLANT, OscillatorSetting.designed(1.0, 6.0, SEED_PLANT)) == ()
    # They lie inside the limit cycle: an inner arc started inside them cannot prove a cycle,
    # the default one (between them and the cycle) does.
    assert not trapping_annulus(SEED_PLANT, slow, inner=0.5).exists
    assert trapping_annulus(SEED_PLANT, slow).exists


def test_identification_from_a_noisy_step_response() -> None:
    """A recorded step of the seed's pendulum (ζ 0.06782, ωn 4.882, G 2.15) at 200 Hz with
    Gaussian encoder noise of 0.01 rad (5.5 % of the final value), seeded."""
    plant = SecondOrderPlant(SEED_ZETA, SEED_OMEGA_N_RAD_S, gain=2.15)
    t, x = simulate_step_response(plant, step_input=2.0, duration_s=20.0, dt_s=0.005)
    final = 2.15 * 2.0 / SEED_OMEGA_N_RAD_S**2
    assert np.max(np.abs(x - step_model(t, final, SEED_ZETA, SEED_OMEGA_N_RAD_S))) < 1e-7
    noisy = x + np.random.default_rng(11).normal(0.0, 0.01, x.size)
    log_dec = identify_log_decrement(t, noisy)
    fit = identify_least_squares(t, noisy, log_dec)
    # The log decrement is the quick, noise-sensitive estimate; the fit uses every sample.
    assert log_dec.zeta == pytest.approx(SEED_ZETA, rel=0.15)
    assert log_dec.omega_n_rad_s == pytest.approx(SEED_OMEGA_N_RAD_S, rel=0.03)
    assert fit.zeta == pytest.approx(SEED_ZETA, rel=0.02)
    assert fit.omega_n_rad_s == pytest.approx(SEED_OMEGA_N_RAD_S, rel=0.002)
    assert fit.final_value_rad == pytest.approx(final, rel=0.005)
    with pytest.raises(DataError, match=r"does not oscillate|peaks"):
        identify_log_decrement(t, np.minimum(t, 1.0))


def test_the_seeds_gain_is_the_reciprocal_of_eq_29s_gain() -> None:
    """Seed 000 §3: c = 2, d = 0 (so ω = ωn) gave A = 1.33 rad and "G = 0.465"."""
    gain = gain_from_amplitude(2.0, 1.33, SEED_OMEGA_N_RAD_S, SEED_ZETA, SEED_OMEGA_N_RAD_S)
    assert 1.0 / gain == pytest.approx(SEED_GAIN, rel=0.01)
