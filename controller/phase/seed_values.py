"""Seed 000's published values (its hardware and its hip assistance), without NumPy, so the
command line can show them as defaults without importing the numerical code."""

from __future__ import annotations

import math

SEED_C_A_NM = 0.1144
"""Seed 000 §3.5, the hip assistance of eqs. (30)-(36): sine (velocity) component of the hip assistance, N m."""
SEED_D_A_NM = 9.0665
"""Seed 000 §3.5, the hip assistance of eqs. (30)-(36): cosine (position) component of the hip assistance, N m."""
SEED_OMEGA_RAD_S = 2.0 * math.pi
"""The 1 s gait cycle of the hip assistance, seed 000 eqs. (30)-(31)."""

SEED_ZETA = 0.06782
"""Damping ratio of the seed's pendulum, identified from a step response (seed 000 §3)."""
SEED_OMEGA_N_RAD_S = 4.882
"""Natural frequency of the seed's pendulum, rad/s (seed 000 §3)."""
SEED_GAIN = 0.465
"""The actuation gain the seed reports; by its own eq. (18) it is the reciprocal of G (see
:func:`controller.phase.oscillator_analysis.gain_from_amplitude`)."""
