"""Never worse than no robot: at the product's defaults the adaptive controllers track at least
as well as ``transparent`` (the whole table over seeds 1-5: ``make never-worse``)."""

from __future__ import annotations

import pytest

from controller.sim.baseline import (
    Trial,
    compare_with_transparent,
    never_worse_table,
    run_trial,
    summary_rows,
)


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    """One seed of every preset and participation, both adaptive controllers (18 sessions)."""
    return summary_rows(compare_with_transparent(seeds=(2,)))


@pytest.mark.parametrize("controller", ["mpc", "optimal"])
def test_the_adaptive_controllers_track_better_than_no_robot(
    rows: list[dict], controller: str
) -> None:
    mine = [r for r in rows if r["controller"] == controller]
    assert len(mine) == 6
    for r in mine:
        where = f"{controller} {r['preset']} {r['participation']}"
        assert r["e_rms_deg"] < r["transparent_e_rms_deg"], where
        if r["preset"] != "mild":  # where help is needed, it shows: at least 1 deg better
            assert r["difference_deg"] < -1.0, where


def test_the_seeds_damping_law_was_worse_than_no_robot() -> None:
    """The cause: the damper on the joint's own velocity brakes an active patient's swing (the
    seed's law; at 2 N m s/rad it made both adaptive controllers worse than no robot)."""
    trial = Trial("mpc", "mild", "active", 1)
    seed_law = run_trial(trial, params={"damping_on": "velocity"})
    none = run_trial(Trial("transparent", "mild", "active", 1))
    assert seed_law["e_rms_deg"] > none["e_rms_deg"]
    assert run_trial(trial)["e_rms_deg"] < none["e_rms_deg"]


def test_the_table_names_every_row(rows: list[dict]) -> None:
    results = compare_with_transparent(["mpc"], ["severe"], ["active"], seeds=(1,), steps=12)
    table = never_worse_table(results)
    assert "| mpc | severe | active |" in table
    assert table.count("\n") == 2
