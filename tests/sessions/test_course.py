"""A course of therapy simulated through the loop, the estimator and a store, planned session by
session: over 10 sessions a recovering patient ends with at least 25 % less robot stiffness at
the knee than at the first session, a regressing one with at least 15 % more, a stable one
within 10 %. The suite runs two seeds; ``make course`` runs five."""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from backend.cli import build_app
from sessions.course import patient_ranges, simulate_course

SEEDS = [int(s) for s in os.environ.get("EXOTUTOR_COURSE_SEEDS", "1,2").split(",")]
STEPS = 6


def _change(recovery: float, seed: int) -> float:
    out = simulate_course(
        {}, preset="moderate", sessions=10, recovery=recovery, seed=seed, steps=STEPS
    )
    change = out["robot_stiffness_change"]
    assert change is not None
    return float(change)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_recovering_patient_ends_with_a_quarter_less_stiffness(seed: int) -> None:
    assert _change(0.2, seed) <= -0.25


@pytest.mark.parametrize("seed", SEEDS)
def test_a_regressing_patient_ends_with_more_stiffness(seed: int) -> None:
    assert _change(-0.15, seed) >= 0.15


@pytest.mark.parametrize("seed", SEEDS)
def test_a_stable_patient_keeps_the_stiffness(seed: int) -> None:
    assert abs(_change(0.0, seed)) <= 0.10


def test_recovery_closes_the_stated_fraction_of_the_gap() -> None:
    first, third = patient_ranges("severe", 0.5, 0), patient_ranges("severe", 0.5, 2)
    # knee, early swing: severe [60, 80], healthy [120, 140]; after two sessions a quarter left
    assert first["knee"]["stiffness_nm_per_rad"][0] == [60.0, 80.0]
    assert third["knee"]["stiffness_nm_per_rad"][0] == [105.0, 125.0]
    worse = patient_ranges("severe", -0.5, 3)["ankle"]["stiffness_nm_per_rad"][1]
    assert worse[0] == 0.0  # stiffness stops at zero


def test_the_command_gives_settings_estimates_and_outcomes_per_session() -> None:
    result = CliRunner().invoke(
        build_app(),
        ["course", "simulate", "--sessions", "2", "--recovery", "0.3", "--steps", "3", "--json"],
        prog_name="exotutor",
    )
    assert result.exit_code == 0, result.output
    text = result.stdout
    out = json.loads(text)
    assert [s["session"] for s in out["sessions"]] == [1, 2]
    for s in out["sessions"]:
        assert {"controller", "beta", "stiffness_max_nm_per_rad", "speed_kmh"} <= set(s["settings"])
        assert all(k is not None for k in s["estimates"]["patient_stiffness_nm_per_rad"])
        assert s["outcomes"]["robot_stiffness_nm_per_rad"] > 0
        assert s["plan"]["settings"]["beta"]["reason"]
    assert result.stderr.count("session ") >= 2
